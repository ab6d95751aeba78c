"""The CURI-like bimanual Franka robot as a MuJoCo model, built in code with `mujoco.MjSpec`.

The arm bodies, joints and inertias are read from the same Panda URDF that the pinocchio
models use (`cafe.robot.panda`), so kinematics and dynamics agree to numerical precision.
The collision STL meshes of `example-robot-data` are used for both collision and display
(the visual `.dae` files cannot be loaded by MuJoCo).

Scene (world = torso frame: x forward, y left, z up; SPEC.md §2):

- `torso`: a static pillar behind the arms; both arm bases (`panda_link0`) are mounted on it
  at the configured, tilted `T_world_ab`.
- two Panda arms, every name prefixed by the arm side (`left/`, `right/`).
- the neck: `neck_base` at `T_world_nb`, hinge `neck_pan` (about z), hinge `neck_tilt`
  (about the panned y, positive looks down), the eye cameras `eye_left`/`eye_right` placed
  exactly per `cafe.robot.neck.T_world_eye`.
- a camera on each hand (`wrist_left`, `wrist_right`) looking along the approach direction.
- `table` (cfg `robot.sim.table`) with a few graspable objects on free joints.

Naming scheme (`<side>` is `left` or `right`):

- arm bodies: `<side>/panda_link0` … `<side>/panda_link7`, `<side>/panda_hand`,
  `<side>/panda_leftfinger`, `<side>/panda_rightfinger`
- arm joints: `<side>/panda_joint1` … `<side>/panda_joint7` (hinges, URDF limits)
- finger joints: `<side>/panda_finger_joint1`, `<side>/panda_finger_joint2` (slides,
  0 … 0.04 m each; gripper width = their sum)
- TCP site: `<side>/panda_hand_tcp` (0.1034 m along the hand's z; z = approach direction)
- arm actuators: `<side>/motor1` … `<side>/motor7` (torque motors, ctrlrange ±tau_max [Nm])
- finger actuators: `<side>/finger1`, `<side>/finger2` (position servos, 0 … 0.04 m each)
- neck: joints and actuators (position servos) `neck_pan`, `neck_tilt`; bodies
  `neck_base` (= `nb`), `neck_pan_link`, `neck_tilt_link` (= `ne`)
- cameras: `eye_left`, `eye_right` (on `neck_tilt_link`), `wrist_left`, `wrist_right` (on
  `<side>/panda_hand`)
- objects: bodies `box_red`, `box_green`, `cylinder_blue`, each with a free joint of the
  same name; static bodies `torso`, `table`; geom `floor`.

Joint damping, armature and friction loss of the arm joints are zero, so MuJoCo's mass
matrix and bias forces equal pinocchio's (the URDF's tiny `damping` is ignored on both sides).

Collision filtering (contype/conaffinity bits): static scene = 1, objects = 2, left arm = 4,
right arm = 8. An arm never collides with itself (a Panda under torque control is not
protected against self-collision by the simulation; the controller's joint limits are), it
collides with the other arm, the objects, the table and the floor; the torso collides with
the arm links from `panda_link3` outwards only (links 0-2 sit on the mount).
"""

from __future__ import annotations

import copy
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from cafe import ARMS
from cafe.config.models import CafeConfig, RobotConfig
from cafe.errors import ModelError
from cafe.robot.neck import R_MJCAM_OPTICAL, T_ne_eye
from cafe.robot.panda import (
    ARM_JOINTS,
    FINGER_JOINTS,
    FINGER_OPEN_Q,
    TCP_FRAME,
    panda_mesh_dir,
    panda_urdf_path,
)

# --- names ----------------------------------------------------------------------------

NECK_JOINTS: tuple[str, str] = ("neck_pan", "neck_tilt")
EYE_CAMERAS: dict[str, str] = {"left": "eye_left", "right": "eye_right"}
WRIST_CAMERAS: dict[str, str] = {"left": "wrist_left", "right": "wrist_right"}
HAND_BODY = "panda_hand"
FINGER_BODIES: tuple[str, str] = ("panda_leftfinger", "panda_rightfinger")
OBJECTS: tuple[str, ...] = ("box_red", "box_green", "cylinder_blue")

FINGER_MAX = FINGER_OPEN_Q
"""Travel of each finger [m] (the gripper opens to 2 x 0.04 m)."""

# Wrist camera on the hand (`panda_hand` frame): beside the hand, optical axes = hand axes
# (z = approach direction, x = hand x, y = hand y); the fingers appear near the image's
# left edge, the scene in front of the gripper fills the image.
T_HAND_WRISTCAM_OPTICAL = pin.SE3(np.eye(3), np.array([0.05, 0.0, 0.03]))

# Collision bits.
_BIT_STATIC, _BIT_OBJECT = 1, 2
_BIT_ARM = {"left": 4, "right": 8}
_TORSO_EXCLUDED_LINKS = ("panda_link0", "panda_link1", "panda_link2")

# Gripper servo: per finger, critically damped (finger mass 0.015 kg) [N/m], max force [N].
_FINGER_KP = 400.0
_FINGER_FORCE = 70.0
# Neck servos [Nm/rad].
_NECK_KP = 50.0

_RGBA_LINK = (0.92, 0.92, 0.92, 1.0)
_RGBA_HAND = {"left": (0.95, 0.55, 0.15, 1.0), "right": (0.15, 0.6, 0.95, 1.0)}
_RGBA_FINGER = (0.2, 0.2, 0.2, 1.0)


def arm_name(side: str, name: str) -> str:
    """Prefixed MuJoCo name of an arm element, e.g. `arm_name('left', 'panda_joint1')`."""
    return f"{side}/{name}"


def motor_name(side: str, k: int) -> str:
    """Torque actuator of joint k (1..7) of arm `side`."""
    return f"{side}/motor{k}"


def finger_actuator_name(side: str, k: int) -> str:
    """Position actuator of finger k (1, 2) of arm `side`."""
    return f"{side}/finger{k}"


def _quat(R: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion [w, x, y, z] of a rotation matrix."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return q


def _rpy(text: str | None) -> np.ndarray:
    vals = [float(v) for v in (text or "0 0 0").split()]
    return pin.rpy.rpyToMatrix(*vals)


def _xyz(text: str | None) -> np.ndarray:
    return np.array([float(v) for v in (text or "0 0 0").split()])


# --- URDF reading ---------------------------------------------------------------------


@dataclass
class _UrdfLink:
    name: str
    mass: float = 0.0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    """About the COM, in the link frame [kg m²]."""
    meshes: list[tuple[str, pin.SE3]] = field(default_factory=list)
    """(collision STL file name, pose in the link frame)."""
    boxes: list[tuple[np.ndarray, pin.SE3]] = field(default_factory=list)
    """(full size [m], pose in the link frame)."""


@dataclass
class _UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    origin: pin.SE3
    axis: np.ndarray
    lower: float = 0.0
    upper: float = 0.0


def _origin(el: ET.Element | None) -> pin.SE3:
    if el is None:
        return pin.SE3.Identity()
    return pin.SE3(_rpy(el.get("rpy")), _xyz(el.get("xyz")))


def _read_urdf(path: Path) -> tuple[dict[str, _UrdfLink], list[_UrdfJoint]]:
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ModelError(f"cannot read URDF {path}: {exc}") from exc
    links: dict[str, _UrdfLink] = {}
    for el in root.findall("link"):
        link = _UrdfLink(el.get("name", ""))
        inertial = el.find("inertial")
        if inertial is not None:
            link.mass = float(inertial.find("mass").get("value", "0"))
            T = _origin(inertial.find("origin"))
            i = inertial.find("inertia")
            v = {k: float(i.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
            inertia = np.array(
                [
                    [v["ixx"], v["ixy"], v["ixz"]],
                    [v["ixy"], v["iyy"], v["iyz"]],
                    [v["ixz"], v["iyz"], v["izz"]],
                ]
            )
            link.com = T.translation.copy()
            link.inertia = T.rotation @ inertia @ T.rotation.T
        for col in el.findall("collision"):
            T = _origin(col.find("origin"))
            geom = col.find("geometry")
            mesh, box = geom.find("mesh"), geom.find("box")
            if mesh is not None:
                link.meshes.append((Path(mesh.get("filename", "")).name, T))
            elif box is not None:
                link.boxes.append((_xyz(box.get("size")), T))
        links[link.name] = link
    joints = []
    for el in root.findall("joint"):
        limit = el.find("limit")
        axis = el.find("axis")
        joints.append(
            _UrdfJoint(
                name=el.get("name", ""),
                type=el.get("type", ""),
                parent=el.find("parent").get("link", ""),
                child=el.find("child").get("link", ""),
                origin=_origin(el.find("origin")),
                axis=_xyz(axis.get("xyz") if axis is not None else "1 0 0"),
                lower=float(limit.get("lower", "0")) if limit is not None else 0.0,
                upper=float(limit.get("upper", "0")) if limit is not None else 0.0,
            )
        )
    needed = set(ARM_JOINTS) | set(FINGER_JOINTS)
    missing = needed - {j.name for j in joints}
    if missing:
        raise ModelError(f"URDF {path} lacks the Panda joints {sorted(missing)}")
    return links, joints


# --- building -------------------------------------------------------------------------


def _add_arm(
    spec: mujoco.MjSpec,
    parent: mujoco.MjsBody,
    side: str,
    T_world_ab: pin.SE3,
    links: dict[str, _UrdfLink],
    joints: list[_UrdfJoint],
) -> None:
    children: dict[str, list[_UrdfJoint]] = {}
    for j in joints:
        children.setdefault(j.parent, []).append(j)
    arm_bits = _BIT_ARM[side]
    other = _BIT_ARM["right" if side == "left" else "left"]

    def add_link(body: mujoco.MjsBody, link: _UrdfLink, T_body_link: pin.SE3) -> None:
        """Geometry (and, for a real body, inertia) of `link` at `T_body_link` in `body`."""
        for fname, T in link.meshes:
            T_b = T_body_link * T
            is_hand = link.name == HAND_BODY
            body.add_geom(
                name=arm_name(side, link.name),
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=f"panda/{Path(fname).stem}",
                pos=T_b.translation,
                quat=_quat(T_b.rotation),
                rgba=_RGBA_HAND[side] if is_hand else _RGBA_LINK,
                contype=arm_bits,
                conaffinity=_BIT_STATIC | _BIT_OBJECT | other,
                group=0,
            )
        for k, (size, T) in enumerate(link.boxes):
            T_b = T_body_link * T
            body.add_geom(
                name=arm_name(side, f"{link.name}_pad{k}"),
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=size / 2,
                pos=T_b.translation,
                quat=_quat(T_b.rotation),
                rgba=_RGBA_FINGER,
                contype=arm_bits,
                conaffinity=_BIT_STATIC | _BIT_OBJECT | other,
                friction=[1.5, 0.01, 0.001],
                condim=4,
                group=3,
            )
        if link.name in FINGER_BODIES:
            # Display mesh for the finger (its collision is the pads above).
            R_vis = np.eye(3) if link.name == FINGER_BODIES[0] else pin.rpy.rpyToMatrix(0, 0, np.pi)
            body.add_geom(
                name=arm_name(side, f"{link.name}_visual"),
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname="panda/finger",
                quat=_quat(T_body_link.rotation @ R_vis),
                pos=T_body_link.translation,
                rgba=_RGBA_FINGER,
                contype=0,
                conaffinity=0,
                group=2,
            )

    def build(body: mujoco.MjsBody, link_name: str, T_body_link: pin.SE3) -> None:
        link = links[link_name]
        add_link(body, link, T_body_link)
        if link.mass > 0:
            if not T_body_link.isIdentity():
                raise ModelError(f"URDF link {link_name} with mass is rigidly merged")
            body.mass = link.mass
            body.ipos = link.com
            I = link.inertia
            body.fullinertia = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
            body.explicitinertial = True
        for j in children.get(link_name, []):
            T_body_child = T_body_link * j.origin
            child = links[j.child]
            if j.type == "fixed":
                if child.mass == 0 and not child.meshes and not children.get(j.child):
                    # A massless leaf frame: a site (the TCP).
                    body.add_site(
                        name=arm_name(side, j.child),
                        pos=T_body_child.translation,
                        quat=_quat(T_body_child.rotation),
                        size=[0.005, 0.005, 0.005],
                        rgba=[1.0, 0.0, 0.0, 0.6],
                        group=4,
                    )
                elif child.mass == 0 and not child.meshes:
                    build(body, j.child, T_body_child)  # pass-through frame (panda_link8)
                else:
                    welded = body.add_body(
                        name=arm_name(side, j.child),
                        pos=T_body_child.translation,
                        quat=_quat(T_body_child.rotation),
                    )
                    build(welded, j.child, pin.SE3.Identity())
                continue
            moving = body.add_body(
                name=arm_name(side, j.child),
                pos=T_body_child.translation,
                quat=_quat(T_body_child.rotation),
            )
            jtype = {
                "revolute": mujoco.mjtJoint.mjJNT_HINGE,
                "prismatic": mujoco.mjtJoint.mjJNT_SLIDE,
            }
            if j.type not in jtype:
                raise ModelError(f"URDF joint {j.name}: unsupported type {j.type!r}")
            moving.add_joint(
                name=arm_name(side, j.name),
                type=jtype[j.type],
                axis=j.axis,
                range=[j.lower, j.upper],
                limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                damping=0.0,
                armature=0.0,
                frictionloss=0.0,
            )
            build(moving, j.child, pin.SE3.Identity())

    base = parent.add_body(
        name=arm_name(side, "panda_link0"),
        pos=T_world_ab.translation,
        quat=_quat(T_world_ab.rotation),
    )
    build(base, "panda_link0", pin.SE3.Identity())

    # Wrist camera on the hand.
    hand = spec.body(arm_name(side, HAND_BODY))
    T = T_HAND_WRISTCAM_OPTICAL
    hand.add_camera(
        name=WRIST_CAMERAS[side],
        pos=T.translation,
        quat=_quat(T.rotation @ R_MJCAM_OPTICAL),
    )


def _set_camera(cam: mujoco.MjsCamera, fovy_deg: float, width: int, height: int) -> None:
    cam.fovy = fovy_deg
    cam.resolution = [width, height]


def _add_neck(spec: mujoco.MjSpec, torso: mujoco.MjsBody, rc: RobotConfig) -> None:
    neck = rc.neck
    T_world_nb = neck.base.se3()
    nb = torso.add_body(
        name="neck_base", pos=T_world_nb.translation, quat=_quat(T_world_nb.rotation)
    )
    # Neck column (display only) from the torso top up to the neck base.
    nb.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.035, 0.05, 0],
        pos=[0, 0, -0.05],
        rgba=[0.3, 0.3, 0.35, 1],
        contype=0,
        conaffinity=0,
        group=1,
    )
    pan = nb.add_body(name="neck_pan_link")
    pan.add_joint(
        name="neck_pan",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 0, 1],
        range=np.deg2rad([-90.0, 90.0]),
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
    )
    # Centre of mass on the joint axes: the neck needs no gravity torque to hold still.
    pan.mass, pan.ipos, pan.inertia, pan.explicitinertial = 0.5, [0, 0, 0], [2e-3] * 3, True
    tilt = pan.add_body(name="neck_tilt_link")  # = the neck end `ne`
    tilt.add_joint(
        name="neck_tilt",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 1, 0],
        range=np.deg2rad([-30.0, 80.0]),
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
    )
    tilt.mass, tilt.ipos, tilt.inertia, tilt.explicitinertial = 1.0, [0, 0, 0], [5e-3] * 3, True
    off = np.asarray(neck.eye_offset, dtype=float)
    # Head (display only), behind the eye plane.
    tilt.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.05, neck.baseline / 2 + 0.04, 0.05],
        pos=[off[0] - 0.06, off[1], off[2]],
        rgba=[0.3, 0.3, 0.35, 1],
        contype=0,
        conaffinity=0,
        group=1,
    )
    for eye in ARMS:
        T = T_ne_eye(eye, off, neck.baseline)
        cam = tilt.add_camera(
            name=EYE_CAMERAS[eye], pos=T.translation, quat=_quat(T.rotation @ R_MJCAM_OPTICAL)
        )
        c = neck.eye_camera
        _set_camera(cam, c.fovy_deg, c.width, c.height)
    for name in NECK_JOINTS:
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=_NECK_KP, dampratio=1.0)
        act.ctrlrange = spec.joint(name).range
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE


def _add_scene(spec: mujoco.MjSpec, rc: RobotConfig) -> mujoco.MjsBody:
    wb = spec.worldbody
    arms = _BIT_ARM["left"] | _BIT_ARM["right"]
    static = dict(contype=_BIT_STATIC, conaffinity=_BIT_OBJECT | arms)
    wb.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3, 3, 0.05],
        rgba=[0.55, 0.6, 0.65, 1],
        **static,
    )
    wb.add_light(name="top", pos=[0.4, 0, 3.0], dir=[0, 0, -1], diffuse=[0.5, 0.5, 0.5])
    torso = wb.add_body(name="torso")
    torso.add_geom(
        name="torso",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.1, 0.14, 0.675],
        pos=[-0.14, 0.0, 0.675],
        rgba=[0.3, 0.3, 0.35, 1],
        **static,
    )
    table = rc.sim.table
    tb = wb.add_body(name="table", pos=table.center)
    half = np.asarray(table.size) / 2
    tb.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=half,
        rgba=[0.6, 0.45, 0.3, 1],
        friction=[0.8, 0.005, 0.0001],
        **static,
    )
    top = table.center[2] + half[2]
    cx, cy = table.center[0], table.center[1]
    # A few objects on the table, between and in front of the two home grippers.
    objects = [
        (
            "box_red",
            mujoco.mjtGeom.mjGEOM_BOX,
            [0.02, 0.02, 0.02],
            [cx - 0.05, cy + 0.1],
            0.05,
            [0.85, 0.15, 0.15, 1],
        ),
        (
            "box_green",
            mujoco.mjtGeom.mjGEOM_BOX,
            [0.025, 0.02, 0.03],
            [cx - 0.05, cy - 0.1],
            0.06,
            [0.15, 0.75, 0.2, 1],
        ),
        (
            "cylinder_blue",
            mujoco.mjtGeom.mjGEOM_CYLINDER,
            [0.02, 0.04, 0],
            [cx + 0.1, cy],
            0.08,
            [0.15, 0.3, 0.85, 1],
        ),
    ]
    for name, gtype, size, xy, mass, rgba in objects:
        hz = size[2] if gtype == mujoco.mjtGeom.mjGEOM_BOX else size[1]
        body = wb.add_body(name=name, pos=[xy[0], xy[1], top + hz])
        body.add_freejoint(name=name)
        body.add_geom(
            name=name,
            type=gtype,
            size=size,
            mass=mass,
            rgba=rgba,
            contype=_BIT_OBJECT,
            conaffinity=0xF,
            condim=4,
            friction=[1.0, 0.005, 0.0001],
        )
    return torso


def build_spec(cfg: CafeConfig | RobotConfig) -> mujoco.MjSpec:
    """The full scene as an (uncompiled) `MjSpec`; see the module docstring for names."""
    rc = cfg.robot if isinstance(cfg, CafeConfig) else cfg
    links, joints = _read_urdf(panda_urdf_path(rc.urdf))
    mesh_dir = panda_mesh_dir() / "collision"
    spec = mujoco.MjSpec()
    spec.modelname = rc.name
    spec.compiler.degree = False
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_AUTO
    spec.meshdir = str(mesh_dir)
    spec.option.timestep = rc.sim.timestep
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    for stem in sorted({Path(f).stem for lk in links.values() for f, _ in lk.meshes} | {"finger"}):
        if not (mesh_dir / f"{stem}.stl").is_file():
            raise ModelError(f"Panda mesh missing: {mesh_dir / (stem + '.stl')}")
        spec.add_mesh(name=f"panda/{stem}", file=f"{stem}.stl")

    torso = _add_scene(spec, rc)
    for side in ARMS:
        _add_arm(spec, torso, side, rc.arms[side].base.se3(), links, joints)
        _set_camera(
            spec.camera(WRIST_CAMERAS[side]),
            rc.wrist_camera.fovy_deg,
            rc.wrist_camera.width,
            rc.wrist_camera.height,
        )
        for link in _TORSO_EXCLUDED_LINKS:
            spec.add_exclude(bodyname1="torso", bodyname2=arm_name(side, link))
        tau_max = rc.limits.tau_max
        for k, jname in enumerate(ARM_JOINTS, start=1):
            act = spec.add_actuator(
                name=motor_name(side, k),
                target=arm_name(side, jname),
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
            )
            act.set_to_motor()
            act.ctrlrange = [-tau_max[k - 1], tau_max[k - 1]]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        for k, jname in enumerate(FINGER_JOINTS, start=1):
            act = spec.add_actuator(
                name=finger_actuator_name(side, k),
                target=arm_name(side, jname),
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
            )
            act.set_to_position(kp=_FINGER_KP, dampratio=1.0)
            act.ctrlrange = [0.0, FINGER_MAX]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-_FINGER_FORCE, _FINGER_FORCE]
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    _add_neck(spec, torso, rc)

    # Offscreen buffer large enough for every configured camera.
    cams = [rc.neck.eye_camera, rc.wrist_camera]
    spec.visual.global_.offwidth = max(640, *(c.width for c in cams))
    spec.visual.global_.offheight = max(480, *(c.height for c in cams))
    spec.visual.map.znear = 0.005
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    return spec


_CACHE: dict[str, mujoco.MjModel] = {}
_CACHE_LOCK = threading.Lock()


def build_model(cfg: CafeConfig | RobotConfig) -> mujoco.MjModel:
    """The compiled model (a private copy; compilation is cached per robot config)."""
    rc = cfg.robot if isinstance(cfg, CafeConfig) else cfg
    key = rc.model_dump_json()
    with _CACHE_LOCK:
        model = _CACHE.get(key)
        if model is None:
            try:
                model = build_spec(rc).compile()
            except ValueError as exc:  # MuJoCo compile errors
                raise ModelError(f"MuJoCo model does not compile: {exc}") from exc
            _CACHE[key] = model
        return copy.deepcopy(model)


# --- ids ------------------------------------------------------------------------------


def _id(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(model, obj, name)
    if i < 0:
        raise ModelError(f"MuJoCo model has no {obj.name.removeprefix('mjOBJ_').lower()} {name!r}")
    return i


@dataclass(frozen=True)
class ArmIds:
    """Indices of one arm's elements in a compiled model (arrays in panda_joint1..7 order)."""

    joints: np.ndarray
    qpos: np.ndarray
    """qpos addresses of the 7 arm joints."""
    dof: np.ndarray
    """qvel / qfrc / qM addresses of the 7 arm joints."""
    motors: np.ndarray
    """Actuator ids of the 7 torque motors."""
    finger_qpos: np.ndarray
    finger_dof: np.ndarray
    finger_actuators: np.ndarray
    tcp_site: int
    hand_body: int
    finger_bodies: np.ndarray
    wrist_camera: int
    base_body: int


@dataclass(frozen=True)
class ModelIds:
    arms: dict[str, ArmIds]
    neck_qpos: np.ndarray
    neck_dof: np.ndarray
    neck_actuators: np.ndarray
    eye_cameras: dict[str, int]
    objects: dict[str, int]
    """Body ids of the objects on the table."""


def model_ids(model: mujoco.MjModel) -> ModelIds:
    """Look up every named element the backend and the tests use."""
    J, A, S, B, C = (
        mujoco.mjtObj.mjOBJ_JOINT,
        mujoco.mjtObj.mjOBJ_ACTUATOR,
        mujoco.mjtObj.mjOBJ_SITE,
        mujoco.mjtObj.mjOBJ_BODY,
        mujoco.mjtObj.mjOBJ_CAMERA,
    )
    arms = {}
    for side in ARMS:
        joints = np.array([_id(model, J, arm_name(side, n)) for n in ARM_JOINTS])
        fingers = np.array([_id(model, J, arm_name(side, n)) for n in FINGER_JOINTS])
        arms[side] = ArmIds(
            joints=joints,
            qpos=model.jnt_qposadr[joints].copy(),
            dof=model.jnt_dofadr[joints].copy(),
            motors=np.array([_id(model, A, motor_name(side, k)) for k in range(1, 8)]),
            finger_qpos=model.jnt_qposadr[fingers].copy(),
            finger_dof=model.jnt_dofadr[fingers].copy(),
            finger_actuators=np.array(
                [_id(model, A, finger_actuator_name(side, k)) for k in (1, 2)]
            ),
            tcp_site=_id(model, S, arm_name(side, TCP_FRAME)),
            hand_body=_id(model, B, arm_name(side, HAND_BODY)),
            finger_bodies=np.array([_id(model, B, arm_name(side, n)) for n in FINGER_BODIES]),
            wrist_camera=_id(model, C, WRIST_CAMERAS[side]),
            base_body=_id(model, B, arm_name(side, "panda_link0")),
        )
    neck = np.array([_id(model, J, n) for n in NECK_JOINTS])
    return ModelIds(
        arms=arms,
        neck_qpos=model.jnt_qposadr[neck].copy(),
        neck_dof=model.jnt_dofadr[neck].copy(),
        neck_actuators=np.array([_id(model, A, n) for n in NECK_JOINTS]),
        eye_cameras={eye: _id(model, C, name) for eye, name in EYE_CAMERAS.items()},
        objects={name: _id(model, B, name) for name in OBJECTS},
    )


def site_pose(model: mujoco.MjModel, data: mujoco.MjData, site: int) -> pin.SE3:
    """`T_world_site` from the last forward pass (allocates: not for the hot path)."""
    del model
    return pin.SE3(data.site_xmat[site].reshape(3, 3).copy(), data.site_xpos[site].copy())


def camera_pose_optical(model: mujoco.MjModel, data: mujoco.MjData, cam: int) -> pin.SE3:
    """`T_world_cam` of a camera as an optical frame (x right, y down, z forward)."""
    del model
    R = data.cam_xmat[cam].reshape(3, 3) @ R_MJCAM_OPTICAL
    return pin.SE3(R, data.cam_xpos[cam].copy())
