"""Pydantic models of the YAML configuration (one robot per file in `configs/`).

Units are SI throughout: metres, radians (angles in the file are in degrees where the key
says `_deg`), seconds, newtons. Frames follow SPEC.md §2: `world` is the torso frame
(x forward, y left, z up). Every model forbids unknown keys so that a typo is reported
instead of silently ignored.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
import pinocchio as pin
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec7 = Annotated[list[float], Field(min_length=7, max_length=7)]
PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Port = Annotated[int, Field(ge=0, le=65535)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PoseConfig(Strict):
    """A rigid transform: translation `p` [m] and roll-pitch-yaw `rpy_deg` [deg].

    The rotation is R = Rz(yaw) · Ry(pitch) · Rx(roll) (pinocchio's `rpyToMatrix`).
    """

    p: Vec3 = [0.0, 0.0, 0.0]
    rpy_deg: Vec3 = [0.0, 0.0, 0.0]

    def rotation(self) -> np.ndarray:
        return pin.rpy.rpyToMatrix(*np.deg2rad(self.rpy_deg))

    def se3(self) -> pin.SE3:
        return pin.SE3(self.rotation(), np.asarray(self.p, dtype=float))


class BoxConfig(Strict):
    """An axis-aligned box in the world frame [m]."""

    min: Vec3
    max: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> BoxConfig:
        if any(lo >= hi for lo, hi in zip(self.min, self.max, strict=True)):
            raise ValueError(
                f"min must be below max on every axis, got min={self.min} max={self.max}"
            )
        return self


class ArmConfig(Strict):
    """One Franka arm mounted on the torso."""

    base: PoseConfig
    """`T_world_ab`: the arm base (panda_link0) in the world frame (tilted on CURI)."""
    home_q: Vec7
    """Home joint configuration [rad]: gripper above the table, pointing down."""
    workspace: BoxConfig
    """Targets are clipped to this box (world frame) [m]."""


class LimitsConfig(Strict):
    """Franka joint limits used by the controller and the simulation."""

    tau_max: Vec7 = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]
    """Joint torque limits [Nm]."""
    tau_rate_max: PosFloat = 1000.0
    """Torque rate limit [Nm/s]."""
    qd_max: Vec7 = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
    """Joint velocity limits [rad/s]."""
    q_margin: NonNegFloat = 0.05
    """Margin kept inside the URDF position limits [rad]."""
    qdd_max: Vec7 = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
    """Joint acceleration limits [rad/s²] (Franka's); the controller's plan keeps them."""
    torque_check_rate_hz: PosFloat = 1000.0
    """Rate at which the robot checks the torque rate of its command [Hz] (the Franka's FCI:
    1 kHz, on the gravity-free torque τ − g(q)). A command sent at a lower rate is held
    over several such cycles, so each change of it must stay ≤ tau_rate_max / this rate."""


class CameraConfig(Strict):
    """A pinhole camera: vertical field of view [deg] and resolution [px]."""

    fovy_deg: Annotated[float, Field(gt=1, lt=179)] = 60.0
    width: Annotated[int, Field(ge=16, le=8192)] = 640
    height: Annotated[int, Field(ge=16, le=8192)] = 480


class NeckConfig(Strict):
    """Neck on top of the torso: a pan (about z) and a tilt (about y) joint, then the eyes."""

    base: PoseConfig = PoseConfig(p=[0.0, 0.0, 1.45])
    """`T_world_nb`: the neck base in the world frame."""
    home_pan_tilt_deg: Vec2 = [0.0, 40.0]
    """Neck joint angles at start [deg]; positive tilt looks down."""
    eye_offset: Vec3 = [0.08, 0.0, 0.12]
    """Centre of the stereo pair in the neck-end frame [m]."""
    baseline: PosFloat = 0.12
    """Distance between the two eye cameras [m]."""
    eye_camera: CameraConfig = CameraConfig(fovy_deg=70.0, width=640, height=480)


class TableConfig(Strict):
    """The table in front of the robot and the objects on it."""

    center: Vec3 = [0.6, 0.0, 0.375]
    """Centre of the table box in the world frame [m]."""
    size: Vec3 = [0.7, 1.2, 0.75]
    """Full extents of the table box [m]; the top is at center.z + size.z / 2."""


class SimConfig(Strict):
    """MuJoCo simulation settings."""

    timestep: PosFloat = 0.001
    """Physics time step [s] (1 kHz)."""
    background: bool | Literal["auto"] = "auto"
    """true: `cafe serve` integrates each tick's physics on a worker thread, beside the
    control loop, as a real arm moves while the control PC waits
    (`cafe.robot.background_physics`); false: inside the tick; "auto": whichever of the two
    costs the loop less, measured while it runs (half a second of each every 10 s:
    `cafe.robot.physics_placement`). Lock-step tests and benches step synchronously."""
    worker: Literal["auto", "native", "python"] = "auto"
    """The background worker: "native" runs the steps without ever taking Python's GIL
    (numba calling libmujoco; Linux on x86-64/aarch64), "python" on a Python thread that
    needs the GIL to wake and report (on the loop's time); "auto": native where it can
    run. `cafe serve` prints which one runs (`cafe.robot.native_physics`)."""
    table: TableConfig = TableConfig()


class RobotConfig(Strict):
    name: str = "curi_sim"
    backend: Literal["mujoco"] = "mujoco"
    urdf: str | None = None
    """Path to the Panda URDF; null = the one shipped in `example-robot-data`."""
    arms: dict[Literal["left", "right"], ArmConfig]
    reach: PosFloat = 0.855
    """r_C: the Franka reach measured from joint 2 [m]."""
    limits: LimitsConfig = LimitsConfig()
    neck: NeckConfig = NeckConfig()
    wrist_camera: CameraConfig = CameraConfig(fovy_deg=58.0, width=424, height=240)
    sim: SimConfig = SimConfig()

    @model_validator(mode="after")
    def _both_arms(self) -> RobotConfig:
        missing = {"left", "right"} - set(self.arms)
        if missing:
            raise ValueError(f"both arms must be configured, missing {sorted(missing)}")
        return self


class OperatorConfig(Strict):
    """The operator's body profile (paper Eq. 1)."""

    arm_length: PosFloat = 0.62
    """r_H: shoulder to wrist [m]."""
    shoulder_distance: PosFloat = 0.38
    """d_H: distance between the two shoulder joints [m]."""


class RetargetConfig(Strict):
    """Coarse-to-fine retargeting (SPEC.md §3)."""

    mode: Literal["natural", "coarse_to_fine", "relative"] = "coarse_to_fine"
    s1: NonNegFloat = 1.0
    """In-plane (ee z) rotation rate at full horizontal stick deflection [rad/s]."""
    s2: NonNegFloat = 1.0
    """Pitch (ee y) rotation rate at full vertical stick deflection [rad/s]."""
    recovery_rate: PosFloat = 1.5
    """ω_rec: angular speed of the SLERP back to natural alignment [rad/s]."""
    snap_angle: PosFloat = 0.02
    """Below this remaining angle the recovery snaps to natural alignment [rad]."""
    max_linear_speed: PosFloat = 1.0
    """Bound on the target's linear speed while tracking [m/s]."""
    max_angular_speed: PosFloat = 3.0
    """Bound on the target's angular speed while tracking [rad/s]."""
    engage_linear_speed: PosFloat = 0.25
    """Bound on the linear speed while converging to the hand after (re-)engagement [m/s]."""
    engage_angular_speed: PosFloat = 1.0
    """Bound on the angular speed while converging after (re-)engagement [rad/s]."""
    converge_tolerance: PosFloat = 0.005
    """Convergence after engagement ends once within this distance [m] (and snap_angle)."""
    R_hand_ee: PoseConfig = PoseConfig(rpy_deg=[180.0, 0.0, 0.0])
    """Constant hand → gripper alignment (only its rotation is used): the hand's pointing
    direction (-z of the hand segment in the neutral pose) maps to the approach direction."""
    relative_scale: PosFloat | None = None
    """Scale of hand displacements in relative mode; null = the natural-mode s per axis."""


class ControllerMappingConfig(Strict):
    """How VR-controller fields map to commands (SPEC.md §7)."""

    trigger_on: Annotated[float, Field(ge=0, le=1)] = 0.6
    trigger_off: Annotated[float, Field(ge=0, le=1)] = 0.4
    grip_close: Annotated[float, Field(ge=0, le=1)] = 0.5
    stick_deadzone: Annotated[float, Field(ge=0, lt=1)] = 0.1
    view_toggle: Literal["primary", "secondary", "stick_click"] = "primary"
    engage_toggle: Literal["primary", "secondary", "stick_click"] = "secondary"

    @model_validator(mode="after")
    def _consistent(self) -> ControllerMappingConfig:
        if self.trigger_off > self.trigger_on:
            raise ValueError(
                f"trigger_off ({self.trigger_off}) must not exceed trigger_on ({self.trigger_on})"
            )
        if self.view_toggle == self.engage_toggle:
            raise ValueError(
                f"view_toggle and engage_toggle must be different buttons, both are "
                f"'{self.view_toggle}'"
            )
        return self


class EndpointConfig(Strict):
    """A point fixed to a frame of the arm model (pinocchio frame name, e.g. panda_link5)."""

    frame: str
    p: Vec3 = [0.0, 0.0, 0.0]
    """Position in that frame [m]."""


class CapsuleConfig(Strict):
    """A capsule (segment a–b swept by a sphere of `radius`) on one arm."""

    name: str
    a: EndpointConfig
    b: EndpointConfig
    radius: PosFloat
    """[m]"""
    static: bool = True
    """Also kept away from the static shapes (false for the links mounted next to the
    torso, which cannot move away from it)."""


class WorldCapsuleConfig(Strict):
    """A static capsule in the world frame (e.g. the torso)."""

    name: str
    a: Vec3
    b: Vec3
    radius: PosFloat
    """[m]"""


class CollisionConfig(Strict):
    """Arm–arm and arm–torso avoidance: minimum-distance constraints between capsules."""

    enabled: bool = True
    margin: NonNegFloat = 0.04
    """Smallest allowed surface distance between two capsules [m]."""
    activation_distance: PosFloat = 0.25
    """Pairs closer than this (surface distance) become constraints [m]."""
    pairs: Annotated[int, Field(ge=1, le=16)] = 4
    """Constraint slots per arm and horizon step: each own capsule's closest obstacle is a
    candidate, the closest `pairs` candidates get the slots."""
    brake_acceleration: PosFloat = 3.0
    """Deceleration of the approach the controller counts on [m/s²]: the approach speed is
    bounded by √(2 a (d − margin)) at a surface distance d."""
    slack_weight: PosFloat = 1e4
    """Penalty on violating the approach-speed bound [(m/s)⁻²] (below the joint velocity
    slack's: a robot limit outranks a clearance)."""
    max_closing_speed: PosFloat = 5.0
    """Bound on how fast two capsules can approach each other [m/s] (two arms at the
    Franka's 1.7 m/s Cartesian limit, elbows faster): far pairs are rechecked only when
    they could have come within `activation_distance`."""
    capsules: list[CapsuleConfig] = []
    """Shapes of one arm (the same for both, in the arm model's frames)."""
    static: list[WorldCapsuleConfig] = []
    """Static shapes in the world frame (the torso)."""


class ImpactConfig(Strict):
    """Bound on the approach speed of the gripper towards the table top (scene config)."""

    enabled: bool = True
    approach_speed: NonNegFloat = 0.03
    """Fastest approach allowed at contact [m/s]."""
    brake_acceleration: PosFloat = 2.0
    """Deceleration counted on above the table [m/s²]: the approach speed is bounded by
    approach_speed + √(2 a h) at a height h of the lowest capsule point above the top."""
    capsules: list[str] = ["hand", "fingers"]
    """Names of the arm capsules (`control.collision.capsules`) checked against the table."""
    slack_weight: PosFloat = 1e4
    """Penalty on violating the approach-speed bound [(m/s)⁻²]."""


class ControlConfig(Strict):
    """MPC impedance controller (SPEC.md §4)."""

    rate_hz: Annotated[float, Field(ge=50, le=2000)] = 500.0
    stiffness_translation: Vec3 = [400.0, 400.0, 400.0]
    """Cartesian stiffness per axis [N/m] (world axes)."""
    stiffness_rotation: Vec3 = [30.0, 30.0, 30.0]
    """Rotational stiffness per axis [Nm/rad]."""
    damping_ratio: PosFloat = 1.0
    """ζ of the impedance model; 1 = critically damped."""
    horizon: Annotated[int, Field(ge=1, le=20)] = 2
    """Number of MPC steps: the first lasts one control period, the others `horizon_dt`.
    Two steps (one period, then 30 ms) keep every limit and the arms apart as well as three
    of 20 ms did, at a QP two thirds the size (docs/control.md, "Issue 12, seventh pass")."""
    horizon_dt: PosFloat = 0.03
    """Step of the MPC prediction after the first [s]."""
    posture_weight: NonNegFloat = 1.0
    """Weight of the null-space posture task (held at `home_q`) [(rad/s²)⁻²]."""
    posture_stiffness: NonNegFloat = 20.0
    """Stiffness of the posture task [1/s²] (critically damped: 2√K_p [1/s])."""
    contact_force_max: PosFloat = 20.0
    """Bound on the impedance (contact) force [N]."""
    contact_torque_max: PosFloat = 3.0
    """Bound on the impedance (contact) torque [Nm]."""
    time_limit: PosFloat = 0.0008
    """OSQP time limit per solve [s]."""
    decoupled_inertia: bool = True
    """Impedance inertia: True = only the translational/rotational diagonal blocks of the
    arm's operational-space inertia (forces move, torques turn the gripper); False = the
    full, coupled one (classic Cartesian impedance)."""
    brake_acceleration: Vec7 = [7.5, 3.75, 5.0, 6.25, 7.5, 10.0, 10.0]
    """Joint deceleration the controller counts on near a position limit [rad/s²] (half the
    Franka's maximum joint accelerations): velocities are bounded by √(2 a d) at a distance
    d from the limit (margin included)."""
    weight_translation: PosFloat = 1.0
    """Weight of the translational impedance-tracking residual [(m/s²)⁻²]."""
    weight_rotation: PosFloat = 0.01
    """Weight of the rotational impedance-tracking residual [(rad/s²)⁻²]."""
    smoothness_weight: NonNegFloat = 1e-5
    """Weight on the change of joint acceleration between steps [(rad/s²)⁻²]."""
    slack_weight_velocity: PosFloat = 1e5
    """Penalty on violating the joint velocity limits [(rad/s)⁻²]."""
    slack_weight_position: PosFloat = 1e5
    """Penalty on violating the joint position limits (with margin) [rad⁻²]."""
    eps_abs: PosFloat = 1e-3
    """OSQP absolute tolerance."""
    eps_rel: PosFloat = 1e-2
    """OSQP relative tolerance (1e-2 halves the iterations of 1e-3 with no visible change in
    the closed loop: the problem is re-solved, warm-started, every tick)."""
    max_iter: Annotated[int, Field(ge=10, le=100000)] = 400
    """OSQP iteration limit per solve (reaching it is a fallback)."""
    osqp_scaling: Annotated[int, Field(ge=0, le=100)] = 5
    """OSQP's Ruiz equilibration passes (its `scaling`), at set-up (the QP built at home)
    and, with `osqp_hold_scaling: false`, again on every matrix update, i.e. every tick. 5
    instead of OSQP's 10: the same QP sequence (bench/solver.py's closed loop, every
    setting solving the same data in one process) costs 79/205/321 µs p50/p95/p99 per arm
    against 114/209/353, with as many unsolved ticks; 3 passes cost more iterations than
    they save (p99 407 µs). 0 does not converge (docs/control.md)."""
    osqp_hold_scaling: bool = True
    """Keep the equilibration OSQP computed at set-up for every tick (the new values scaled
    with it) instead of its recomputing it from scratch on each matrix update: update +
    solve per arm p50 45 → 31 µs in bench/osqp_sweep.py's replay, the same iterations, the
    closed-loop scenarios as safe (docs/control.md, "Issue 12, tenth pass"). Needs OSQP's C
    API and the OSQP version whose workspace it reads; elsewhere OSQP rescales as before
    (`cafe serve` says which)."""
    gripper_open_width: PosFloat = 0.08
    """Finger opening commanded when the gripper is open [m]."""
    velocity_margin: Annotated[float, Field(ge=0, lt=0.5)] = 0.1
    """Fraction of qd_max the QP's (soft) velocity bound stays below, so that a small slack
    never reaches the robot's limit."""
    guard_velocity_margin: Annotated[float, Field(ge=0, lt=0.5)] = 0.03
    """Fraction of qd_max the final command guard keeps (after the QP or the fallback)."""
    torque_margin: Annotated[float, Field(ge=0, lt=0.5)] = 0.02
    """Fraction of the torque limit the QP keeps as headroom for OSQP's tolerance (the
    final clamp uses the full limit)."""
    command_step_margin: Annotated[float, Field(ge=0, lt=0.9)] = 0.3
    """Fraction of the command-step limit (τ̇_max per 1 kHz cycle) the QP keeps free: OSQP's
    primal residual is relative to the largest row (~0.1-0.2 Nm at eps_rel 1e-2), the same
    order as the 1 Nm step; the final clamp uses the full limit."""
    feedforward: bool = True
    """Use the target's motion: its (filtered, speed-limited) velocity feeds the impedance
    damping and the predicted target over the horizon."""
    feedforward_filter_s: NonNegFloat = 0.01
    """Time constant of the low-pass filter on the target velocity estimated from
    consecutive targets [s]."""
    feedforward_linear_speed_max: PosFloat = 1.0
    """Target speed used for feed-forward is clipped to this [m/s]."""
    feedforward_angular_speed_max: PosFloat = 3.0
    """[rad/s]"""
    fallback_limit_stiffness: PosFloat = 400.0
    """Fallback law: spring pushing a joint back inside the position margin [1/s²]."""
    fallback_limit_damping: NonNegFloat = 40.0
    """Fallback law: damping of that spring [1/s]."""
    collision: CollisionConfig = CollisionConfig()
    impact: ImpactConfig = ImpactConfig()


class NetworkConfig(Strict):
    """Sockets (SPEC.md §7, §8)."""

    host: str = "127.0.0.1"
    """Address the UDP sockets bind to."""
    pose_port: Port = 9763
    controller_port: Port = 9764
    zmq_pub: str = "tcp://127.0.0.1:5556"
    allowlist: list[str] = []
    """Source addresses accepted; empty = any (still locked to the first sender)."""
    source_lock_timeout: PosFloat = 1.0
    """A locked stream is released after its sender has been silent this long [s]."""
    max_datagram: Annotated[int, Field(ge=64, le=65507)] = 8192
    """Longer datagrams are dropped and counted [bytes]."""
    mvn_character: Annotated[int, Field(ge=0, le=255)] = 0
    """MVN character (avatar) id whose poses drive the arms; other characters are ignored
    and counted as `pose_ignored` (docs/mvn.md)."""

    rcvbuf_bytes: Annotated[int, Field(ge=65536, le=1 << 30)] = 4 << 20
    """Kernel receive buffer asked for each UDP socket (SO_RCVBUF) [bytes], so bursts and
    foreign floods do not push the operator's datagrams out; the kernel may grant less
    (Linux: net.core.rmem_max), the banner shows what it granted."""
    decode_budget: Annotated[int, Field(ge=1, le=1024)] = 8
    """Datagrams decoded per stream per control period at most; newer ones waiting beyond
    that replace older ones (counted as superseded), so a flood costs a bounded slice of
    each period [count]."""

    @field_validator("controller_port")
    @classmethod
    def _distinct_ports(cls, port: int, info: ValidationInfo) -> int:
        if port != 0 and port == info.data.get("pose_port"):
            raise ValueError(
                f"must differ from network.pose_port (both are {port}; 0 = any free port)"
            )
        return port


ImageSize = Annotated[
    list[Annotated[int, Field(ge=16, le=4096)]], Field(min_length=2, max_length=2)
]
"""[width, height] of an image [px]."""


# --- issue #14: the perception process (`cafe.perception`), `vis.stream.*` -----------------
class StreamConfig(Strict):
    """The perception process: camera rendering/streaming and the operator's web page."""

    enabled: bool = True
    """Start the perception process with `cafe serve` (simulated robot; `--no-view` too)."""
    host: str = "127.0.0.1"
    """Address the web page and its WebSocket bind to."""
    port: Port = 8080
    """TCP port of the web page (0: a free port, printed at start)."""
    rate_hz: Annotated[float, Field(ge=1, le=120)] = 30.0
    """Frame rate of the camera stream [Hz]."""
    eye_size: ImageSize = [640, 480]
    """Streamed eye camera images, [width, height] [px] (same vertical field of view)."""
    wrist_size: ImageSize = [320, 240]
    """Streamed wrist camera images, [width, height] [px]."""
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 80
    """JPEG quality of the streamed images (simplejpeg)."""
    nice: Annotated[int, Field(ge=0, le=19)] = 10
    """The perception process lowers its own priority by this much and runs SCHED_BATCH
    (the control loop wins; `cafe.priority`)."""
    source: Literal["mujoco"] = "mujoco"
    """Where the camera images come from (`cafe.perception.sources`)."""
    stale_after: PosFloat = 1.0
    """No `state` message for this long → the page says the stream is lost [s]."""


class VisConfig(Strict):
    """Situated wrist views (SPEC.md §6)."""

    layout: Literal["situated", "static", "none"] = "situated"
    f_w: PosFloat = 0.5
    """Focal length of the wrist-view plane in the Unity eye frame [m]; must be < f_e."""
    f_e: PosFloat = 1.0
    """Focal length at which the client draws the primary eye view [m]."""
    offset: Vec2 = [0.08, 0.03]
    """In-plane offset of the RIGHT wrist view from its anchor (Unity x right, y up) [m];
    the left view uses it mirrored in x (`mirror_left`), so both views sit outward of
    their grippers and neither covers a hand."""
    mirror_left: bool = True
    """Mirror `offset` in x for the left wrist view."""
    scale: PosFloat = 0.12
    """Width of the drawn wrist view on the plane [m]."""
    fixed_u: dict[Literal["left", "right"], Vec2] = {"left": [-0.2, -0.12], "right": [0.2, -0.12]}
    """View centres of the static layout on the wrist-view plane [m]."""
    rate_hz: Annotated[float, Field(ge=1, le=200)] = 30.0
    stream: StreamConfig = StreamConfig()  # issue #14

    def offset_for(self, side: str) -> list[float]:
        """The in-plane offset of `side`'s wrist view [m]."""
        dx, dy = self.offset
        return [-dx, dy] if side == "left" and self.mirror_left else [dx, dy]

    @model_validator(mode="after")
    def _focal(self) -> VisConfig:
        if not self.f_w < self.f_e:
            raise ValueError(f"f_w ({self.f_w}) must be smaller than f_e ({self.f_e})")
        return self


class ServiceConfig(Strict):
    """Service-level timing and real-time isolation (`cafe/service/realtime.py`)."""

    input_timeout: PosFloat = 0.1
    """No valid pose for an arm for longer than this → that arm holds [s]."""
    status_period: PosFloat = 2.0
    """Period of the one-line status print [s]."""
    realtime: bool = False
    """Real-time isolation where permitted: SCHED_FIFO at `rt_priority` for the loop
    thread and `mlockall` of the process; where not permitted, one line says so and the
    service runs normally."""
    rt_priority: Annotated[int, Field(ge=1, le=99)] = 40
    """SCHED_FIFO priority of the loop thread (1-99): above every normal process, below
    PREEMPT_RT's interrupt threads (50), which deliver the operator's datagrams."""
    cpu: Annotated[int, Field(ge=0)] | None = None
    """Pin the loop thread to this CPU (checked against `os.sched_getaffinity`); null =
    no pinning. Applies whether or not `realtime` is on."""
    tick_wait: Literal["auto", "spin", "sleep"] = "auto"
    """How the control task waits for a deadline. "spin": sleep on the event loop's
    millisecond timers until 1.5 ms before it, then yield-spin (the loop serves datagrams
    and publishing meanwhile) and busy-wait the last 200 µs: one core stays busy and each
    tick starts hot. "sleep": sleep on a Linux timerfd until min(0.8 ms, 0.4 period)
    before it (µs wake-ups; asyncio timers where there is none), then yield and spin:
    ~80 % of a core. "auto" (default): "sleep" when
    SCHED_FIFO took effect (`realtime`: a spinning SCHED_FIFO thread runs into the
    kernel's RT throttling, 50 ms stopped every second, while a sleeping one preempts
    everything the moment it wakes), else "spin" (without priority a sleeping loop wakes
    late on a busy or virtual CPU). Numbers: docs/configuration.md."""


class CafeConfig(Strict):
    """The whole configuration file."""

    robot: RobotConfig
    operator: OperatorConfig = OperatorConfig()
    retarget: RetargetConfig = RetargetConfig()
    controller: ControllerMappingConfig = ControllerMappingConfig()
    control: ControlConfig = ControlConfig()
    network: NetworkConfig = NetworkConfig()
    vis: VisConfig = VisConfig()
    service: ServiceConfig = ServiceConfig()
