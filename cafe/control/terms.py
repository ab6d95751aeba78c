"""Rigid-body terms of one arm at the current state, from pinocchio (world frame).

Everything is computed into preallocated arrays (`ModelTerms`), so that the 500 Hz loop
allocates as little as possible. Per tick: one `pin.computeAllTerms`, then one compiled
call (`terms_kernel.terms_values`) that reads pinocchio's `Data` through numpy views onto
its own memory (`vector_view`) and writes every public array; the pinocchio/numpy path
(`ModelTerms._update_numpy`) stays as the reference (`CAFE_NUMBA=0`, and the tests).
"""

from __future__ import annotations

import ctypes

import numpy as np
import pinocchio as pin

from cafe.control import qp_kernel, terms_kernel
from cafe.robot.panda import TCP_FRAME

NV = 7
"""Joints per arm."""


def _address(a: np.ndarray) -> int:
    return int(a.__array_interface__["data"][0])


def vector_view(vec, width: int, parts: tuple[str, ...]) -> np.ndarray | None:
    """A read-only (len(vec) x width) numpy view onto the contiguous elements of a
    pinocchio std::vector of SE3 (`parts` rotation, translation: 12 doubles, R column-major)
    or Motion (linear, angular: 6), or None where the memory is not laid out so (another
    pinocchio build). The elements' own numpy views (`vec[j].rotation`, ...) already point
    into `Data`, which never reallocates them after `createData`; this checks each element's
    address and values once, so that one array replaces a Python-level copy per element per
    tick. The caller keeps the `Data` alive as long as the view."""
    n = len(vec)
    base = _address(getattr(vec[0], parts[0]))
    offset = 0
    for j in range(n):
        offset = 0
        for name in parts:
            part = getattr(vec[j], name)
            if _address(part) != base + 8 * (j * width + offset):
                return None
            offset += part.size
    if offset != width:
        return None
    buf = (ctypes.c_double * (n * width)).from_address(base)
    view = np.frombuffer(buf, dtype=np.float64).reshape(n, width)
    view.flags.writeable = False
    for j in range(n):
        offset = 0
        for name in parts:
            part = np.asarray(getattr(vec[j], name))
            if not np.array_equal(view[j, offset : offset + part.size], part.ravel(order="F")):
                return None
            offset += part.size
    return view


SE3_PARTS = ("rotation", "translation")
MOTION_PARTS = ("linear", "angular")


class ModelTerms:
    """M, h, J, J̇q̇ and the TCP pose of one arm, for one state (q, q̇).

    Frames: `J_world_ee` and `a_world_ee_bias` are LOCAL_WORLD_ALIGNED: the linear part is
    the velocity/acceleration of the TCP point, the angular part the angular velocity of
    the TCP frame, both in world axes.
    """

    def __init__(self, model: pin.Model, frame: str = TCP_FRAME) -> None:
        self.model = model
        self._data = model.createData()
        if not model.existFrame(frame):
            from cafe.control.errors import ControlSetupError

            raise ControlSetupError(f"frame '{frame}' not found in the arm model")
        self.frame_id = model.getFrameId(frame)
        k = terms_kernel
        self._out = np.zeros(k.SIZE)
        """All public arrays below, packed (views at `terms_kernel`'s offsets)."""
        self.M = self._out[k.M_AT : k.M_AT + NV * NV].reshape(NV, NV)
        """Joint-space inertia M(q) [kg m², kg m], symmetric."""
        self.M_inv = self._out[k.MINV_AT : k.MINV_AT + NV * NV].reshape(NV, NV)
        """Its inverse."""
        self.h = self._out[k.H_AT : k.H_AT + NV]
        """Non-linear effects h(q, q̇) = C(q, q̇) q̇ + g(q) [Nm]."""
        self.g = self._out[k.G_AT : k.G_AT + NV]
        """Gravity torque g(q) [Nm] (a Franka compensates it itself: its command is τ − g)."""
        self.J_world_ee = self._out[k.J_AT : k.J_AT + 6 * NV].reshape(6, NV)
        """TCP Jacobian, LOCAL_WORLD_ALIGNED, rows [v; ω] [m/rad, 1]."""
        self.a_world_ee_bias = self._out[k.BIAS_AT : k.BIAS_AT + 6]
        """J̇ q̇: classical TCP acceleration at q̈ = 0, [m/s², rad/s²] world axes."""
        self.p_world_ee = self._out[k.P_AT : k.P_AT + 3]
        """TCP position in the world frame [m]."""
        self.R_world_ee = self._out[k.R_AT : k.R_AT + 9].reshape(3, 3)
        self.R_world_ee[:] = np.eye(3)
        """TCP orientation in the world frame."""
        self.v_world_ee = self._out[k.V_AT : k.V_AT + 6]
        """TCP twist J q̇ [m/s, rad/s] world axes."""
        self._zero = np.zeros(NV)
        self._lower = np.tril(np.ones((NV, NV), dtype=bool), -1)
        d = self.data
        f = model.frames[self.frame_id]
        self._parent = int(f.parentJoint)
        self._frame = np.concatenate(
            [f.placement.rotation.ravel(order="F"), f.placement.translation]
        )
        """The TCP frame in its parent joint: R (column-major), p."""
        self.oMi = vector_view(d.oMi, 12, SE3_PARTS)
        """Joint placements (njoints x 12: R column-major, t), a view onto `data.oMi`."""
        self._views = (d.M, d.J, d.nle, d.g, self.oMi, vector_view(d.v, 6, MOTION_PARTS))
        self._views += (vector_view(d.a, 6, MOTION_PARTS),)
        self.compiled = qp_kernel.AVAILABLE and all(x is not None for x in self._views)
        """`update` runs `terms_kernel.terms_values` on pinocchio's memory (else the numpy
        reference `_update_numpy`)."""

    @property
    def data(self) -> pin.Data:
        """pinocchio's workspace at the last state (read-only attribute: the kernel's views
        point into this `Data`)."""
        return self._data

    def update(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Recompute every term at (q [rad], q̇ [rad/s]). `data` then holds
        `computeAllTerms`' results (placements `oMi`, `v`, `a` at q̈ = 0, `J`, `M`, ...;
        not the frame placements `oMf`)."""
        if self.compiled:
            pin.computeAllTerms(self.model, self._data, q, qd)
            dM, dJ, nle, g, oMi, v, a = self._views
            if terms_kernel.terms_values(
                dM, dJ, nle, g, oMi, v, a, self._frame, self._parent, qd, self._out
            ):
                return
        self._update_numpy(q, qd)

    def _update_numpy(self, q: np.ndarray, qd: np.ndarray) -> None:
        """`update` with pinocchio calls and numpy copies (the reference of the kernel)."""
        m, d, fid = self.model, self.data, self.frame_id
        pin.computeAllTerms(m, d, q, qd)  # M, nle, joint Jacobians, placements, velocities
        M = self.M
        M[:] = d.M
        # pinocchio fills the upper triangle: mirror it.
        np.copyto(M, M.T, where=self._lower)
        Mi = self.M_inv
        Mi[:] = pin.computeMinverse(m, d, q)
        np.copyto(Mi, Mi.T, where=self._lower)
        self.h[:] = d.nle
        self.g[:] = d.g  # computeAllTerms fills it too
        pin.updateFramePlacement(m, d, fid)
        self.J_world_ee[:] = pin.getFrameJacobian(m, d, fid, pin.LOCAL_WORLD_ALIGNED)
        # J̇q̇ = the TCP acceleration with q̈ = 0 (second-order forward kinematics).
        pin.forwardKinematics(m, d, q, qd, self._zero)
        acc = pin.getFrameClassicalAcceleration(m, d, fid, pin.LOCAL_WORLD_ALIGNED)
        bias = self.a_world_ee_bias
        bias[:3] = acc.linear
        bias[3:] = acc.angular
        oMf = d.oMf[fid]
        self.p_world_ee[:] = oMf.translation
        self.R_world_ee[:] = oMf.rotation
        np.dot(self.J_world_ee, qd, out=self.v_world_ee)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q) [Nm] (allocates; for set-up and resets, not the hot loop)."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()
