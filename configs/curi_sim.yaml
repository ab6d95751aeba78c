# cafe configuration: the CURI-like bimanual Franka robot simulated in MuJoCo.
# This is the full CaFe-TeleVision system: coarse_to_fine retargeting + situated wrist views.
# Units: m, rad (keys ending in _deg are degrees), s, N. Frames: see SPEC.md §2 / README.
# `cafe config show` prints every value (defaults included) and the derived ones.

robot:
  name: curi_sim
  backend: mujoco
  urdf: null                     # null = Panda URDF from the example-robot-data package
  reach: 0.855                   # r_C, Franka reach from joint 2 [m]
  arms:
    left:
      base: {p: [0.05, 0.18, 1.0], rpy_deg: [-30.0, 0.0, 0.0]}   # T_world_ab, tilted outward
      home_q: [-0.1723, 0.6149, 0.1793, -2.3239, 1.1091, 2.6683, -0.3033]
      workspace: {min: [0.20, -0.30, 0.70], max: [1.00, 0.70, 1.55]}
    right:
      base: {p: [0.05, -0.18, 1.0], rpy_deg: [30.0, 0.0, 0.0]}
      home_q: [0.1723, 0.6149, -0.1793, -2.3239, -1.1091, 2.6683, 1.8741]
      workspace: {min: [0.20, -0.70, 0.70], max: [1.00, 0.30, 1.55]}
  limits:
    tau_max: [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]   # [Nm]
    tau_rate_max: 1000.0                                  # [Nm/s]
    qd_max: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61] # [rad/s]
    q_margin: 0.05                                        # [rad]
  neck:
    base: {p: [0.0, 0.0, 1.45], rpy_deg: [0.0, 0.0, 0.0]}  # T_world_nb
    home_pan_tilt_deg: [0.0, 40.0]
    eye_offset: [0.08, 0.0, 0.12]
    baseline: 0.12
    eye_camera: {fovy_deg: 70.0, width: 640, height: 480}
  wrist_camera: {fovy_deg: 58.0, width: 424, height: 240}
  sim:
    timestep: 0.001
    table: {center: [0.6, 0.0, 0.375], size: [0.7, 1.2, 0.75]}

operator:
  arm_length: 0.62               # r_H [m]
  shoulder_distance: 0.38        # d_H [m]

retarget:
  mode: coarse_to_fine           # natural | coarse_to_fine | relative
  s1: 1.0                        # in-plane rotation rate at full stick [rad/s]
  s2: 1.0                        # pitch rate at full stick [rad/s]
  recovery_rate: 1.5             # SLERP angular speed after release [rad/s]
  snap_angle: 0.02               # [rad]
  max_linear_speed: 1.0          # [m/s]
  max_angular_speed: 3.0         # [rad/s]
  engage_linear_speed: 0.25      # [m/s]
  engage_angular_speed: 1.0      # [rad/s]
  R_hand_ee: {rpy_deg: [180.0, 0.0, 0.0]}

controller:
  trigger_on: 0.6
  trigger_off: 0.4
  grip_close: 0.5
  stick_deadzone: 0.1
  view_toggle: primary           # A/X
  engage_toggle: secondary       # B/Y

control:
  rate_hz: 500.0
  stiffness_translation: [400.0, 400.0, 400.0]   # [N/m]
  stiffness_rotation: [30.0, 30.0, 30.0]         # [Nm/rad]
  damping_ratio: 1.0             # critical damping of the impedance model
  decoupled_inertia: true        # forces move, torques turn the gripper (false: classic impedance)
  contact_force_max: 20.0        # [N]
  contact_torque_max: 3.0        # [Nm]
  horizon: 2                     # MPC steps: one control period, then horizon_dt each
  horizon_dt: 0.03               # [s]; 2 x 30 ms: issue 12, seventh pass (docs/control.md)
  posture_weight: 1.0            # null-space posture toward home_q
  posture_stiffness: 20.0        # [1/s^2]
  brake_acceleration: [7.5, 3.75, 5.0, 6.25, 7.5, 10.0, 10.0]   # near joint limits [rad/s^2]
  time_limit: 0.0008             # OSQP time limit per solve [s]; over it -> fallback law
  velocity_margin: 0.1           # QP's velocity bound at 0.9 qd_max; the final guard at 0.97
  # Feed-forward of the target's motion: off in the service for now. With 60 Hz operator
  # input the retargeted target moves in speed-limited bursts, whose differentiated twist
  # made the QP hit its time limit (idle 2-core Xeon, bench/loop.py 30 s: 2.7 % missed
  # ticks and 921 fallbacks with it, 0.11 % and 11 without). The lock-step tracking
  # suite and bench/control_steps.py turn it on (smooth targets); see docs/control.md.
  feedforward: false
  collision:                     # arm-arm / arm-torso: capsules, linearised distance rows
    margin: 0.04                 # smallest surface distance kept [m]
    activation_distance: 0.25    # pairs closer than this become constraints [m]
    pairs: 4                     # constraint slots per arm and horizon step
    brake_acceleration: 3.0      # approach speed <= sqrt(2 a (d - margin)) [m/s^2]
    capsules:                    # per arm, in the arm model's frames; static: false = not vs the torso
      - {name: shoulder, a: {frame: panda_link1, p: [0, 0, -0.14]}, b: {frame: panda_link1, p: [0, -0.06, 0]}, radius: 0.075, static: false}
      - {name: upper_arm_low, a: {frame: panda_link2, p: [0, 0, 0.06]}, b: {frame: panda_link2, p: [0, -0.13, 0]}, radius: 0.075, static: false}
      - {name: upper_arm, a: {frame: panda_link3, p: [0, 0, -0.07]}, b: {frame: panda_link3, p: [0.08, 0.05, 0]}, radius: 0.075}
      - {name: elbow, a: {frame: panda_link4, p: [0, 0, 0.03]}, b: {frame: panda_link4, p: [-0.08, 0.1, 0]}, radius: 0.075}
      - {name: forearm, a: {frame: panda_link5, p: [0, 0.035, -0.21]}, b: {frame: panda_link5, p: [0, 0.035, 0]}, radius: 0.085}
      - {name: wrist, a: {frame: panda_link6}, b: {frame: panda_link6, p: [0.1, 0.03, 0]}, radius: 0.07}
      - {name: flange, a: {frame: panda_link7, p: [0.015, 0.015, 0.06]}, b: {frame: panda_link7, p: [0.015, 0.015, 0.1]}, radius: 0.075}
      - {name: hand, a: {frame: panda_hand, p: [0, -0.07, 0.02]}, b: {frame: panda_hand, p: [0, 0.07, 0.02]}, radius: 0.05}
      - {name: fingers, a: {frame: panda_hand, p: [0, -0.05, 0.085]}, b: {frame: panda_hand, p: [0, 0.05, 0.085]}, radius: 0.03}
    static:                      # world frame: the torso box (x -0.24..-0.04, y +-0.14, z 0..1.35)
      - {name: torso, a: [-0.14, 0.0, 0.2], b: [-0.14, 0.0, 1.35], radius: 0.175}
  impact:                        # approach speed towards the table top (robot.sim.table)
    approach_speed: 0.03         # at contact [m/s]; above it + sqrt(2 a h)
    brake_acceleration: 2.0      # [m/s^2]
    capsules: [hand, fingers]

network:
  host: 127.0.0.1
  pose_port: 9763
  controller_port: 9764
  zmq_pub: tcp://127.0.0.1:5556
  allowlist: []

vis:
  layout: situated               # situated | static | none
  f_w: 0.5
  f_e: 1.0
  offset: [0.08, 0.03]           # right view; the left one is mirrored in x
  scale: 0.12

service:
  input_timeout: 0.1             # [s]
  status_period: 2.0             # [s]
  realtime: false                # true: SCHED_FIFO + mlockall where permitted (else one line says why)
  rt_priority: 40                # SCHED_FIFO priority of the loop thread (1-99), below IRQ threads (50)
  cpu: null                      # pin the loop thread to this CPU (null: no pinning)
  tick_wait: auto                # auto: sleep (timerfd) under SCHED_FIFO, else spin; or spin | sleep
