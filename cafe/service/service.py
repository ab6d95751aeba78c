"""The teleoperation service: a thin asyncio shell around the pure `TeleopCore`.

The shell owns what the core must not: the sockets (UDP intake, ZeroMQ PUB), the tasks
(500 Hz control, 30 Hz publisher, status line), the clock, the signals and the printing.
Everything between a decoded sample and a torque happens in `cafe.teleop.core`.

Lifecycle (like uvicorn's server): `startup()` builds everything and binds the sockets,
`main_loop()` runs the tasks until a shutdown is requested, `shutdown()` stops them in
order — first holding the arms, then closing the intake, stopping the publisher and the
control task, stopping the robot, closing the ZeroMQ socket. The first SIGINT/SIGTERM
requests the shutdown and restores the default action of both signals, so any further one
ends the process at once, from the kernel, however busy the event loop is.
"""

from __future__ import annotations

import asyncio
import functools
import gc
import math
import signal
import sys
import time
from collections.abc import Callable

from cafe import ARMS
from cafe.config import CafeConfig
from cafe.io import intake
from cafe.io.counters import Counters
from cafe.io.wire import TOPIC_ANCHORS, TOPIC_SCENE, TOPIC_STATE
from cafe.io.zmq_pub import Publisher
from cafe.robot.hal import RobotHAL
from cafe.robot.scene import SceneSource
from cafe.service.control_loop import ControlTask, LoopStats
from cafe.service.deadline_timer import DeadlineTimer
from cafe.service.intake import UdpStream, open_udp_socket
from cafe.service.messages import state_message
from cafe.service.slack import CostEstimate, SlackGate
from cafe.teleop.core import TeleopCore, run_tick

SUMMARY_PERIOD = 0.5
"""Loop percentiles in `state` and the status line are refreshed this often [s]."""
CONTROLLER_KEEP = 32
"""Controller datagrams waiting to be decoded at most (every one carries button edges,
so the queue is deeper than the pose stream's)."""

MessageBuilder = Callable[[int, float], dict]
"""Builds one PUB payload from (seq, t [s])."""


class Service:
    """Everything `cafe serve` runs, in one process."""

    def __init__(
        self,
        cfg: CafeConfig,
        *,
        hal: RobotHAL | None = None,
        clock: Callable[[], float] = time.perf_counter,
        print_status: bool = True,
        viewer: bool = False,
    ) -> None:
        self.cfg = cfg
        self.clock = clock
        self.print_status = print_status
        self.viewer = viewer
        if hal is None:
            from cafe.robot.mujoco_backend import MujocoRobot

            hal = MujocoRobot(cfg)
            if cfg.robot.sim.background:
                from cafe.robot.background_physics import BackgroundPhysics

                hal = BackgroundPhysics(
                    hal, cfg.robot.sim.worker, adaptive=cfg.robot.sim.background == "auto"
                )
        self.hal = hal
        self.core = TeleopCore(cfg)
        self.derived = self.core.derived
        self.period = self.core.period
        # issue #14: `scene` topic (MuJoCo qpos + model fingerprint) for the perception
        # process's renderer; None for a HAL without a simulation.
        self.scene = SceneSource.from_hal(self.hal)
        self.counters = Counters()
        self.record_toggles = 0
        """Rising edges of the left thumbstick click, sent as `state.record_toggle`: the
        recorder in the perception process starts/saves an episode on each (issue #15)."""
        self.stats = LoopStats()
        self.control = ControlTask(
            self._tick,
            cfg.control.rate_hz,
            self.stats,
            clock=clock,
            after_tick=self._after_tick,
            precise_timer=cfg.service.tick_wait == "sleep",
        )
        self.topics: list[tuple[str, MessageBuilder]] = [
            (TOPIC_ANCHORS, self.core.anchors_message),
            (TOPIC_STATE, self._state_message),
        ]
        """What the publisher task sends, in order, every 1/vis.rate_hz: add a topic here."""
        if self.scene is not None:  # issue #14: what the perception renderer draws
            self.topics.append((TOPIC_SCENE, self.scene.message))
        self.slack_gate = SlackGate(
            self.control.ticked,
            self.control.slack,
            lambda: self.control.running,
            clock=clock,
            activity=self.stats.late.activity,
        )
        """The publisher's, the status line's and the demo operator's jobs run only in a
        tick's slack (`cafe.service.slack`): they share the control task's thread."""
        self._costs: dict[str, CostEstimate] = {}
        self.publisher: Publisher | None = None
        self.streams: list[UdpStream] = []
        self.pose_port: int | None = None
        self.controller_port: int | None = None
        self._tasks: list[asyncio.Task] = []
        self._stop = asyncio.Event()
        self._signals = 0
        self._pub_seq = 0
        self._summary: dict[str, float] = self.stats.summary()
        self._summary_t = -math.inf
        self.started_at = 0.0
        self.exit_code = 0

    @property
    def retargeters(self):
        """The core's retargeters (read-only use: tests, tools)."""
        return self.core.retargeters

    # ------------------------------------------------------------------ start-up
    async def startup(self) -> None:
        loop = asyncio.get_running_loop()
        net = self.cfg.network
        core, counters = self.core, self.counters

        def on_pose(sample, now: float) -> None:
            if sample.poses:
                core.on_hands(sample.poses, now)

        def on_superseded_sample() -> None:
            counters.pose_samples_superseded += 1

        def on_controller(sides, now: float) -> None:
            left = sides.get("left")
            if left is not None and left.click_edge:
                self.record_toggles += 1  # the recorder's start/save toggle (issue #15)
            core.on_controller(sides, now)

        pose_sock = open_udp_socket(net.host, net.pose_port, net.rcvbuf_bytes, "pose_port")
        try:
            ctrl_sock = open_udp_socket(
                net.host, net.controller_port, net.rcvbuf_bytes, "controller_port"
            )
        except BaseException:
            pose_sock.close()
            raise
        # Sockets first (a `BindError` leaves nothing to undo), then the robot.
        try:
            self.hal.start()
            core.start(self.hal.read_state(), self.clock())
        except BaseException:
            pose_sock.close()
            ctrl_sock.close()
            raise
        self.streams = [
            UdpStream(
                pose_sock,
                intake.PoseIntake(net, counters),
                on_pose,
                counters,
                "pose_superseded",
                self.clock,
                decode_budget=net.decode_budget,
                keep=net.decode_budget,
                newest_only=True,
                on_superseded_result=on_superseded_sample,
                max_datagram=net.max_datagram,
                slack=self.control.slack,
                name="pose datagrams",
                activity=self.stats.late.activity,
            ),
            UdpStream(
                ctrl_sock,
                intake.ControllerIntake(net, self.cfg.controller, counters),
                on_controller,
                counters,
                "controller_superseded",
                self.clock,
                decode_budget=net.decode_budget,
                keep=CONTROLLER_KEEP,
                max_datagram=net.max_datagram,
                slack=self.control.slack,
                name="controller datagrams",
                activity=self.stats.late.activity,
            ),
        ]
        for stream in self.streams:
            stream.start(loop)
        self.pose_port = self.streams[0].port
        self.controller_port = self.streams[1].port
        self.publisher = Publisher(net.zmq_pub)
        self.started_at = self.clock()
        if self.viewer:
            open_viewer = getattr(self.hal, "open_viewer", None)
            if open_viewer is None or not open_viewer():
                print(
                    "cafe: --viewer: no display (DISPLAY/WAYLAND_DISPLAY unset) or the MuJoCo "
                    "viewer could not start; running headless",
                    file=sys.stderr,
                    flush=True,
                )
        # Everything allocated so far lives for the whole run: keep it out of the GC's way.
        gc.collect()
        gc.freeze()

    def install_signal_handlers(self) -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._on_signal, sig)

    def _on_signal(self, sig: int) -> None:
        """A stop request: the first call starts the ordered shutdown; later calls are
        signals that had arrived before the loop handled the first one, so the same request."""
        self._signals += 1
        if self._signals > 1:
            # Queued before the default action was back: coreutils `timeout` (and any
            # supervisor that signals the process and then its group) sends the same signal
            # twice within microseconds. Only a signal after this point is a second request,
            # and the kernel's default action ends the process for it.
            return
        # From now on the kernel's default action handles SIGINT/SIGTERM: a second
        # Ctrl-C ends the process even if the loop is busy or stuck in the shutdown.
        for other in (signal.SIGINT, signal.SIGTERM):
            signal.signal(other, signal.SIG_DFL)
        self.request_stop()

    def request_stop(self) -> None:
        self._stop.set()

    @property
    def stop_requested(self) -> asyncio.Event:
        """Set once a stop was asked for (a signal, `request_stop`): wait on it, do not set."""
        return self._stop

    # ------------------------------------------------------------------ control
    def _tick(self) -> None:
        core, stats = self.core, self.stats
        for stream in self.streams:
            if stream.deferred_waiting:  # arrived without slack to decode: this tick uses it
                stream.process()
        _, _, t_command = run_tick(core, self.hal, self.clock(), clock=self.clock)
        stats.compute_us.add(core.compute_s * 1e6)
        for side in ARMS:
            stats.solve_us[side].add(core.controllers[side].last_solve_s * 1e6)
            arrival = core.fresh_pose_arrivals[side]
            if arrival == arrival:  # not nan: this tick used a new pose first
                stats.pose_to_command_us.add((t_command - arrival) * 1e6)

    def _after_tick(self) -> None:
        for stream in self.streams:
            stream.new_period()

    @property
    def tick_wait(self) -> str:
        """How the control task waits ("spin" | "sleep"): `choose_tick_wait` settles "auto"."""
        return "sleep" if self.control.precise_timer else "spin"

    def choose_tick_wait(self, fifo: bool) -> str:
        """Settle `service.tick_wait` once SCHED_FIFO is known (`fifo`: it took effect on
        the loop thread), before `main_loop`; returns the banner's description."""
        choice = self.cfg.service.tick_wait
        if choice == "auto":
            choice = "sleep" if fifo else "spin"
        self.control.precise_timer = choice == "sleep"
        why = " (auto: SCHED_FIFO)" if self.cfg.service.tick_wait == "auto" and fifo else ""
        if choice == "spin":
            return "spin (one core busy, lowest lateness without real-time priority)"
        if DeadlineTimer.open_possible():
            lead = self.control.timer_lead * 1e3
            return f"sleep on a timerfd{why} until {lead:.1f} ms before each tick, then spin"
        return f"spin{why} (no timerfd here: asyncio timers wake 1.5 ms early, then spin)"

    def hold_arms(self) -> None:
        """Freeze every arm at its measured pose (first step of any shutdown)."""
        self.core.hold_all(self.hal.read_state(), self.clock())

    # ------------------------------------------------------------------ publishing
    def qp_fallbacks(self) -> int:
        return self.core.qp_fallbacks()

    def _state_message(self, seq: int, t: float) -> dict:
        snap = self.core.snapshot()
        summary = self.loop_summary()
        return state_message(
            snap, summary, self.stats.missed_ticks, self.counters, seq, t, self.record_toggles
        )

    def _send_topic(self, topic: str, build: MessageBuilder, seq: int, t: float) -> bool:
        assert self.publisher is not None
        return self.publisher.send(topic, build(seq, t), plain=True)

    def loop_summary(self) -> dict[str, float]:
        """Loop percentiles, recomputed at most every `SUMMARY_PERIOD` seconds (the
        publisher refreshes them in a tick's slack first: `_summary_due`)."""
        if self._summary_due():
            self._refresh_summary()
        return self._summary

    def _summary_due(self) -> bool:
        return self.clock() - self._summary_t > SUMMARY_PERIOD

    def _refresh_summary(self) -> None:
        self._summary = self.stats.summary()
        self._summary_t = self.clock()

    async def run_in_slack(self, name: str, job: Callable[[], object], patience: float):
        """Run `job()` on the loop thread where the slack before the next tick fits its
        recent cost (one `CostEstimate` per `name`), at the latest after `patience` [s];
        returns its result. For any work that shares the loop (publisher, status line,
        the demo operator)."""
        cost = self._costs.get(name)
        if cost is None:
            cost = self._costs[name] = CostEstimate()
        return await self.slack_gate.run(job, cost, patience, name)

    async def _publish_task(self) -> None:
        period = 1.0 / self.cfg.vis.rate_hz
        t0 = self.clock()
        k = 0
        while not self._stop.is_set():
            k += 1
            delay = t0 + k * period - self.clock()
            if delay < -period:  # stalled: re-anchor the schedule instead of bursting
                t0, k = self.clock(), 0
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))
            # Each message is a job that runs only where the slack before the next tick
            # fits it, back to back while it lasts (docs/service.md, "Work beside the
            # loop"); the round still ends within half a period where no tick leaves room.
            t = time.time()
            seq = self._pub_seq
            patience = 0.5 * period / (len(self.topics) + 1)
            for topic, build in self.topics:
                job = functools.partial(self._send_topic, topic, build, seq, t)
                await self.run_in_slack(topic, job, patience)
            self._pub_seq += 1
            if self._summary_due():  # after the messages: the anchors' timing comes first
                await self.run_in_slack("summary", self._refresh_summary, patience)
            sync = getattr(self.hal, "sync_viewer", None)
            if sync is not None:
                sync()

    def status_line(self) -> str:
        s = self.stats
        c = self.counters
        m = self.loop_summary()
        snap = self.core.snapshot()
        # Distance TCP → target [mm]: shows at a glance that the arms follow; ",held" when
        # collision avoidance holds the arm back, ",table" when the table slows it.
        modes = " ".join(
            f"{side[0].upper()}={a.mode.value}({a.tracking_error * 1e3:.0f}mm"
            f"{',held' if a.held_back else ''}{',table' if a.impact_limited else ''})"
            for side, a in snap.arms.items()
        )
        return (
            f"[cafe] t={self.clock() - self.started_at:6.1f}s rate={m['rate_hz']:6.1f}Hz "
            f"late_p99={m['lateness_p99_us']:5.0f}us "
            f"compute_p99={m['compute_p99_us']:5.0f}us missed={s.missed_ticks} "
            f"fallbacks={snap.qp_fallbacks} pose ok/bad={c.pose_ok}/{c.pose_bad} "
            f"ctrl ok/bad={c.controller_ok}/{c.controller_bad} {modes}"
        )

    async def _status_task(self) -> None:
        period = self.cfg.service.status_period
        while not self._stop.is_set():
            try:
                await asyncio.wait_for(self._stop.wait(), timeout=period)
            except TimeoutError:
                await self.run_in_slack("status", self._print_status_line, min(0.05, period))

    def _print_status_line(self) -> None:
        print(self.status_line(), flush=True)

    # ------------------------------------------------------------------ main loop
    def add_task(self, coro, name: str) -> asyncio.Task:
        task = asyncio.get_running_loop().create_task(coro, name=name)
        self._tasks.append(task)
        return task

    async def main_loop(self, duration: float | None = None) -> None:
        control = asyncio.get_running_loop().create_task(self.control.run(), name="control")
        self.add_task(self._publish_task(), "publish")
        if self.print_status:
            self.add_task(self._status_task(), "status")
        try:
            if duration is None:
                await self._stop.wait()
            else:
                try:
                    await asyncio.wait_for(self._stop.wait(), timeout=duration)
                except TimeoutError:
                    pass
        finally:
            await self.shutdown(control)

    async def shutdown(self, control: asyncio.Task) -> None:
        self._stop.set()
        # 1. Hold the arms where they are; the control task keeps them there meanwhile.
        self.hold_arms()
        # 2. No more input.
        for stream in self.streams:
            stream.close()
        self.streams = []
        # 3. Stop the publisher, status and demo tasks.
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        # 4. A few more held ticks, then stop the control task.
        await asyncio.sleep(5 * self.period)
        self.control.stop()
        await asyncio.gather(control, return_exceptions=True)
        # 5. Stop the robot and close the publisher.
        self.hal.stop()
        if self.publisher is not None:
            self.publisher.close()
        gc.unfreeze()


def print_banner(service: Service, demo: bool) -> None:
    cfg = service.cfg
    net = cfg.network
    rcvbuf = ", ".join(f"{s.rcvbuf_bytes // 1024} KiB" for s in service.streams)
    who = "built-in demo (a process of its own)" if demo else "waiting for datagrams"
    print(
        f"cafe serve — robot {cfg.robot.name} ({cfg.robot.backend}), mode {cfg.retarget.mode}, "
        f"layout {cfg.vis.layout}, control {cfg.control.rate_hz:.0f} Hz\n"
        f"  pose UDP        {net.host}:{service.pose_port}  (Xsens MVN type 02 or JSON)\n"
        f"  controller UDP  {net.host}:{service.controller_port}  (receive buffers {rcvbuf})\n"
        f"  ZeroMQ PUB      {net.zmq_pub}  (topics: "
        f"{', '.join(topic for topic, _ in service.topics)} @ {cfg.vis.rate_hz:.0f} Hz)\n"
        f"  operator        {who}; "
        f"press {cfg.controller.engage_toggle} (B/Y) to engage an arm; Ctrl-C stops",
        file=sys.stdout,
        flush=True,
    )
