"""The robot side: the hardware-abstraction layer (HAL), its MuJoCo backend and the
pinocchio models the controller uses."""
