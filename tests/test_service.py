"""Integration tests of the running service over real loopback sockets (UDP in, ZeroMQ
out), the real MuJoCo model and the real OSQP controller. No wall-clock assertions: the
tests wait for states, with generous time-outs."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pinocchio as pin
import pytest
import yaml

from cafe.config import config_from_dict
from cafe.control import osqp_capi
from cafe.io.controller import ControllerRaw
from cafe.retarget.mapping import natural_target
from cafe.service.kernel_work import conntrack_buckets, kernel_work_line
from tests.service_helpers import loopback_config, running_service

REST = {
    "left": (np.array([0.33, -0.08, -0.24]), np.eye(3)),
    "right": (np.array([0.33, 0.08, -0.24]), np.eye(3)),
}


def predicted_target(service, side, p_sh, R_sh) -> pin.SE3:
    """Natural mode (Eq. 2-3), clipped to the workspace box, in the world frame."""
    der = service.derived
    T_ab_ee = natural_target(
        p_sh, R_sh, der.s, der.arms[side].T_ab_w, service.cfg.retarget.R_hand_ee.rotation()
    )
    T = der.arms[side].T_world_ab * T_ab_ee
    box = service.cfg.robot.arms[side].workspace
    return pin.SE3(T.rotation, np.clip(T.translation, box.min, box.max))


def pose_of(arm_state: dict, key: str) -> pin.SE3:
    p = np.array(arm_state[key]["p"])
    w, x, y, z = arm_state[key]["q"]
    return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), p)


async def wait_for_state(reader, pred, timeout: float, what: str) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = await reader.next("state", fresh=False)
        if pred(msg):
            return msg
    raise AssertionError(f"timed out waiting for {what}")


@contextlib.asynccontextmanager
async def streaming(operator, hands, **kw):
    """Poses (and controller samples, from the `ctrl` dict, which may be changed meanwhile)
    stream without a gap while the body runs; the tests wait for states, not for times,
    so a loaded machine that misses ticks converges later, not differently."""
    streamer = asyncio.ensure_future(operator.stream(hands, 3600.0, **kw))
    try:
        yield
    finally:
        streamer.cancel()
        await asyncio.gather(streamer, return_exceptions=True)


def converged(m) -> bool:
    return all(
        m["arms"][s]["mode"] == "natural" and not m["arms"][s]["converging"]
        for s in ("left", "right")
    )


async def engage(operator, reader, hands) -> None:
    for side in ("left", "right"):
        await operator.press(side, "secondary", hands)
    await wait_for_state(
        reader,
        lambda m: all(m["arms"][s]["mode"] == "natural" for s in ("left", "right")),
        5.0,
        "both arms natural",
    )


@pytest.fixture
def svc_cfg(cfg):
    return loopback_config(cfg)


async def test_mvn_poses_drive_natural_targets(cfg):
    """MVN datagrams (one sample split over two datagrams) move the targets as Eq. 2-3
    predict; turning the whole body does not change them. (Input timeout 1 s: a loaded
    machine's scheduling gaps must not trigger the watchdog here; it has its own test.)"""
    svc_cfg = loopback_config(cfg, service={"input_timeout": 1.0})
    hands = {
        "left": (np.array([0.36, -0.02, -0.20]), pin.rpy.rpyToMatrix(0.1, -0.2, 0.15)),
        "right": (np.array([0.30, 0.10, -0.26]), pin.rpy.rpyToMatrix(-0.1, 0.1, -0.2)),
    }
    turned = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, 0.7), np.array([1.0, -2.0, 1.3]))

    async with running_service(svc_cfg) as (service, operator, reader):
        expected = {s: predicted_target(service, s, *hands[s]) for s in ("left", "right")}

        def on_target(m) -> bool:
            for side in ("left", "right"):
                got = pose_of(m["arms"][side], "target_world")
                if np.abs(got.translation - expected[side].translation).max() > 2e-5:
                    return False
                if np.linalg.norm(pin.log3(got.rotation.T @ expected[side].rotation)) > 2e-5:
                    return False
            return True

        await engage(operator, reader, hands)
        # Converge at the engage speed, with samples split over two datagrams; then the
        # targets sit on the natural poses (to 2e-5) and the grippers follow (2 cm).
        async with streaming(operator, hands, max_items=3, T_g_t8=turned):
            msg = await wait_for_state(
                reader, lambda m: converged(m) and on_target(m), 30.0, "targets on the hands"
            )
            assert msg["counters"]["pose_bad"] == 0
            assert msg["counters"]["pose_ok"] > 10

            def follows(m) -> bool:
                return on_target(m) and all(
                    np.linalg.norm(
                        pose_of(m["arms"][s], "ee_world").translation
                        - pose_of(m["arms"][s], "target_world").translation
                    )
                    < 0.02
                    for s in ("left", "right")
                )

            await wait_for_state(reader, follows, 30.0, "grippers on the targets")


async def test_fine_mode_rotates_and_recovers(cfg):
    # A slow recovery (0.3 rad/s: over a second), so that `recovering` is published even
    # if the machine is loaded; the deterministic per-tick check is in test_teleop_core.
    ctrl: dict = {}
    slow = loopback_config(cfg, retarget={"recovery_rate": 0.3}, service={"input_timeout": 1.0})
    async with running_service(slow) as (service, operator, reader):
        natural = predicted_target(service, "right", *REST["right"])

        def right_target(m) -> pin.SE3:
            return pose_of(m["arms"]["right"], "target_world")

        def angle_to_natural(m, key="target_world") -> float:
            R = pose_of(m["arms"]["right"], key).rotation
            return float(np.linalg.norm(pin.log3(natural.rotation.T @ R)))

        await engage(operator, reader, REST)
        async with streaming(operator, REST, ctrl=ctrl):
            msg = await wait_for_state(
                reader,
                lambda m: converged(m) and right_target(m).isApprox(natural, 1e-6),
                30.0,
                "natural",
            )
            before = right_target(msg)
            ctrl["right"] = ControllerRaw(trigger=0.9, stick=np.array([1.0, 0.0]))
            msg = await wait_for_state(
                reader, lambda m: angle_to_natural(m) > 0.3, 30.0, "fine rotation"
            )
            assert msg["arms"]["right"]["mode"] == "fine"
            assert msg["arms"]["left"]["mode"] == "natural"
            during = right_target(msg)
            # Rotation about the gripper's own z axis (Eq. 5); the approach axis stays put.
            R_rel = before.rotation.T @ during.rotation
            np.testing.assert_allclose(R_rel[:, 2], [0.0, 0.0, 1.0], atol=1e-6)
            np.testing.assert_allclose(during.translation, before.translation, atol=1e-6)
            # The measured gripper turns too.
            ctrl["right"] = ControllerRaw(trigger=0.9)
            await wait_for_state(
                reader, lambda m: angle_to_natural(m, "ee_world") > 0.3, 30.0, "gripper turned"
            )
            # Release: recovering, then natural alignment again.
            ctrl["right"] = ControllerRaw(trigger=0.0)
            await wait_for_state(
                reader, lambda m: m["arms"]["right"]["mode"] == "recovering", 5.0, "recovering"
            )
            await wait_for_state(
                reader, lambda m: m["arms"]["right"]["mode"] == "natural", 30.0, "natural"
            )
            msg = await reader.next("state")
        assert msg["arms"]["right"]["mode"] == "natural"
        assert angle_to_natural(msg) < 1e-3


async def test_watchdog_holds_and_resumes_without_jump(svc_cfg):
    rl = svc_cfg.retarget
    async with running_service(svc_cfg) as (service, operator, reader):
        await engage(operator, reader, REST)
        await operator.stream(REST, 1.0)
        # 150 ms without poses → hold, target frozen at the measured pose.
        await asyncio.sleep(0.15)
        msg = await wait_for_state(
            reader,
            lambda m: all(m["arms"][s]["mode"] == "hold" for s in ("left", "right")),
            1.0,
            "hold",
        )
        for side in ("left", "right"):
            held = pose_of(msg["arms"][side], "target_world")
            ee = pose_of(msg["arms"][side], "ee_world")
            assert np.linalg.norm(held.translation - ee.translation) < 0.01
        # Resume with the hand 10 cm elsewhere: the target moves at bounded speed.
        moved = {s: (p + np.array([0.0, 0.0, 0.07]), R) for s, (p, R) in REST.items()}
        previous = {s: service.retargeters[s].target for s in ("left", "right")}
        t_prev = time.perf_counter()
        for _ in range(60):
            operator.send_pose(moved)
            await asyncio.sleep(1 / 60)
            now = time.perf_counter()
            for side in ("left", "right"):
                target = service.retargeters[side].target
                step = np.linalg.norm(target.translation - previous[side].translation)
                # bounded by the max speed over the elapsed time (+ one update of slack)
                assert step <= rl.max_linear_speed * (now - t_prev + 0.1) + 1e-9
                previous[side] = target
            t_prev = now
        modes = {service.retargeters[s].mode.value for s in ("left", "right")}
        assert modes == {"natural"}


async def test_fuzzed_datagrams_are_counted_and_do_not_move_the_arms(svc_cfg):
    """Thousands of random, truncated, oversized, wrong-version, NaN and bad-JSON
    datagrams: the service keeps running, counts them, the arms stay, input works after."""
    rng = np.random.default_rng(7)
    good_pose = __import__("tests.service_helpers", fromlist=["mvn_datagrams"]).mvn_datagrams(
        1, REST
    )[0]
    good_ctrl = (
        b'{"v":1,"seq":1,"t":0.0,"left":{"trigger":0.0,"grip":0.0,"stick":[0,0],'
        b'"stick_click":false,"primary":false,"secondary":true}}'
    )

    def garbage(good: bytes) -> bytes:
        kind = rng.integers(7)
        if kind == 0:
            return rng.bytes(int(rng.integers(1, 400)))
        if kind == 1:
            return good[: int(rng.integers(1, len(good)))]
        if kind == 2:
            return good + rng.bytes(int(rng.integers(9000, 20000)))
        if kind == 3:
            return good.replace(b'"v":1', b'"v":2').replace(b"MXTP02", b"MXTP99")
        if kind == 4:
            if good.startswith(b"MXTP"):
                return good[:24] + np.full(len(good) - 24, 255, np.uint8).tobytes()
            return good.replace(b'"trigger":0.0', b'"trigger":NaN')
        if kind == 5:
            return b"{" * int(rng.integers(1, 3000))
        b = bytearray(good)
        b[int(rng.integers(len(b)))] ^= 0xFF
        return bytes(b)

    def pose_accounted(c) -> int:
        return c.pose_ok + c.pose_bad + c.pose_ignored + c.pose_superseded

    def ctrl_accounted(c) -> int:
        return c.controller_ok + c.controller_bad + c.controller_superseded

    async with running_service(svc_cfg) as (service, operator, reader):
        start = await reader.next("state")
        q0 = {s: np.array(start["arms"][s]["q"]) for s in ("left", "right")}
        counters = service.counters
        base_pose, base_ctrl = pose_accounted(counters), ctrl_accounted(counters)
        n, batch = 3000, 4
        # Paced by the service's own counters: the next few datagrams go out only once the
        # previous ones have been counted, so no kernel buffer or machine speed matters.
        for k in range(0, n, batch):
            for _ in range(batch):
                operator.send_raw_pose(garbage(good_pose))
                operator.send_raw_controller(garbage(good_ctrl))
            deadline = time.monotonic() + 30.0
            while (
                pose_accounted(counters) - base_pose < k + batch
                or ctrl_accounted(counters) - base_ctrl < k + batch
            ):
                assert time.monotonic() < deadline, f"datagrams not counted: {counters}"
                await asyncio.sleep(0.001)
        msg = await reader.next("state")
        c = msg["counters"]
        assert counters.kernel_dropped == 0
        # Every datagram counted exactly once, none superseded (never more than `batch`
        # waiting), nearly all invalid (a few bit flips still decode as valid poses). Pose
        # garbage that keeps the header of the sample already taken (counter 1) is ignored
        # unread, as a repeat, instead of decoded and found bad.
        assert pose_accounted(counters) - base_pose == n
        assert ctrl_accounted(counters) - base_ctrl == n
        assert c["pose_superseded"] == 0 and c["controller_superseded"] == 0, c
        assert c["pose_bad"] > 0.3 * n and c["controller_bad"] > 0.85 * n, c
        assert c["pose_ok"] < 0.02 * n and c["controller_ok"] < 0.02 * n, c
        for side in ("left", "right"):
            assert msg["arms"][side]["mode"] in ("idle", "hold")
            assert np.max(np.abs(np.array(msg["arms"][side]["q"]) - q0[side])) < 2e-3
        # Valid input still works afterwards.
        await engage(operator, reader, REST)
        assert (await reader.next("state"))["counters"]["pose_ok"] > c["pose_ok"]


def test_sigint_exits_zero(svc_cfg, tmp_path):
    path = tmp_path / "cfg.yaml"
    data = svc_cfg.model_dump(mode="json")
    data["service"]["status_period"] = 0.5
    # The 1 kHz mode, end to end: the banner's conntrack advice follows control.rate_hz.
    data["control"]["rate_hz"] = 1000.0
    path.write_text(yaml.safe_dump(data))
    proc = subprocess.Popen(
        [sys.executable, "-m", "cafe.cli", "serve", "--config", str(path), "--demo"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if line.startswith("[cafe]"):
                break
        assert any(line.startswith("[cafe]") for line in lines), "".join(lines) + proc.stderr.read()
        # The banner says how OSQP runs (control.osqp_hold_scaling, on by default).
        solver = [line for line in lines if line.strip().startswith("QP solver")]
        held = osqp_capi.held_scaling_available() is None
        expected = "Ruiz scaling held from set-up" if held else "Ruiz scaling redone every tick"
        assert len(solver) == 1 and expected in solver[0], "".join(lines)
        # Realtime is off here: the conntrack collector is named where this machine has a
        # table larger than advised at 1 kHz (8 192; 262 144 buckets on the project's VMs),
        # else nothing.
        kernel = [line.strip() for line in lines if line.strip().startswith("kernel work")]
        named = kernel_work_line(conntrack_buckets(), False, 1000.0)
        assert kernel == ([] if named is None else [f"kernel work     {named}"]), "".join(lines)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert "arms held" in out


async def test_first_signal_restores_the_default_action(svc_cfg):
    """After the first SIGINT/SIGTERM the kernel's default action is back, so a second one
    ends the process at once, whatever the event loop is doing."""
    from cafe.service.service import Service

    service = Service(svc_cfg, print_status=False)
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        service._on_signal(signal.SIGINT)
        assert service._stop.is_set()
        assert signal.getsignal(signal.SIGINT) is signal.SIG_DFL
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


async def test_a_signal_sent_twice_at_once_is_one_stop_request(svc_cfg, monkeypatch):
    """coreutils `timeout` signals the process and then its process group: both copies are
    queued before the loop handles the first. They are one request (ordered shutdown, exit
    code 0), not a second Ctrl-C that forces the exit and skips holding the arms."""
    from cafe.service.service import Service

    forced: list[int] = []
    monkeypatch.setattr(os, "_exit", forced.append)
    service = Service(svc_cfg, print_status=False)
    loop = asyncio.get_running_loop()
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    service.install_signal_handlers()
    try:
        # Both signals are raised in this one callback, so the loop cannot handle the first
        # before the second is queued (raise() delivers to this thread before it returns).
        loop.call_soon(lambda: [signal.raise_signal(signal.SIGTERM) for _ in range(2)])
        await asyncio.wait_for(service.stop_requested.wait(), timeout=30)
        for _ in range(10):  # let the loop run the second queued handler too
            await asyncio.sleep(0)
        assert service._signals == 2
        assert forced == []
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    finally:
        for sig, handler in saved.items():
            loop.remove_signal_handler(sig)
            signal.signal(sig, handler)


@pytest.mark.parametrize(
    ("setting", "fifo", "expected"),
    [
        pytest.param("auto", False, "spin", id="auto-no-priority-spins"),
        pytest.param("auto", True, "sleep", id="auto-under-sched-fifo-sleeps"),
        pytest.param("spin", True, "spin", id="spin-stays"),
        pytest.param("sleep", False, "sleep", id="sleep-stays"),
    ],
)
def test_tick_wait_follows_the_config_and_the_scheduler(svc_cfg, setting, fifo, expected):
    """`service.tick_wait: auto` sleeps (timerfd) only where SCHED_FIFO took effect: a
    spinning SCHED_FIFO loop runs into the kernel's RT throttling."""
    from cafe.service.service import Service

    data = svc_cfg.model_dump(mode="json")
    data["service"]["tick_wait"] = setting
    service = Service(config_from_dict(data, "test"), print_status=False)
    line = service.choose_tick_wait(fifo)
    assert service.tick_wait == expected
    assert service.control.precise_timer == (expected == "sleep")
    assert line.startswith(expected)
