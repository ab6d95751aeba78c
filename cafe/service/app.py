"""`cafe serve`: check the addresses, run the service on uvloop until Ctrl-C (or
`--duration`), with the real-time isolation the config asks for.

Start-up failures that the user can fix (a host that is not this machine's, a port in
use) are `ConfigError`s: one line naming the key and the address, exit code 2.
"""

from __future__ import annotations

import asyncio
import sys

from cafe.config import CafeConfig
from cafe.config.network import check_network
from cafe.errors import ConfigError
from cafe.service.kernel_work import conntrack_buckets, kernel_work_line
from cafe.service.realtime import RtStatus, apply_realtime, validate_cpu


def _abort_startup(service) -> None:
    """Undo what a failed `startup()` did before failing (the robot was started)."""
    try:
        service.hal.stop()
    except Exception as exc:  # noqa: BLE001 - already failing; say it, keep the first error
        print(f"cafe: while stopping the robot after a failed start: {exc}", file=sys.stderr)


def startup_error(cfg: CafeConfig, exc: Exception) -> ConfigError | None:
    """The one-line error for a bind that failed inside `startup()` although the checks
    before it passed (another process took the port in between); None if `exc` is not a
    bind failure. (uvloop's bind errors carry no errno, so the checks are rerun: the
    holder most likely still holds the port, and they name the key.)"""
    from cafe.io.zmq_pub import PublisherError

    if isinstance(exc, PublisherError):
        hint = " (is another cafe serve running?)" if "in use" in str(exc) else ""
        return ConfigError(f"network.zmq_pub: {exc}{hint}")
    try:
        check_network(cfg.network)
    except ConfigError as named:
        return named
    if "bind" not in str(exc).lower():
        return None
    net = cfg.network
    return ConfigError(
        f"network: cannot bind UDP {net.host}:{net.pose_port}/{net.controller_port}: "
        f"{getattr(exc, 'strerror', None) or exc}"
    )


async def _serve(
    cfg: CafeConfig,
    demo: bool,
    viewer: bool,
    duration: float | None,
    view: bool = True,
    record: tuple[str, str | None] | None = None,
) -> int:
    from cafe.child_process import READY_TIMEOUT, wait_all_ready
    from cafe.io.zmq_pub import PublisherError
    from cafe.perception.launch import ViewProcess, view_wanted
    from cafe.service.demo_process import DemoProcess
    from cafe.service.service import Service, print_banner

    service = Service(cfg, viewer=viewer)
    try:
        await service.startup()
    except (OSError, PublisherError) as exc:
        _abort_startup(service)
        error = startup_error(cfg, exc)
        if error is None:
            raise
        raise error from None
    service.install_signal_handlers()
    # issue #14: the perception process (cameras + operator web page) beside the service,
    # started before the loop thread is pinned, so it does not inherit the pinning.
    view_proc = None
    if view_wanted(cfg, view):
        extra = []
        if record is not None:  # issue #15: the recorder lives in the perception process
            extra = ["--record", record[0], "--task", record[1] or "teleoperation demonstration"]
            extra += ["--auto"] if demo else []
        view_proc = ViewProcess(cfg, service.publisher.endpoint, extra)
        view_proc.start()
        service.add_task(view_proc.stop_with(), "view")  # SIGTERM when the shutdown starts
    # The scripted operator in a process of its own, as a real one sends from elsewhere.
    demo_proc = None
    if demo:
        demo_proc = DemoProcess(
            cfg.network.host, service.pose_port, service.controller_port, cfg.service.cpu
        )
        demo_proc.start()
        service.add_task(demo_proc.stop_with(), "demo")
    # The loop thread is this one: it gets the priority and the pinning; threads started
    # so far (ZeroMQ's I/O thread) and later keep normal priority.
    rt = apply_realtime(cfg.service.realtime, cfg.service.rt_priority, cfg.service.cpu)
    print_banner(service, demo)
    print(f"  realtime        {rt.line()}", flush=True)
    fifo = rt.scheduler.status is RtStatus.APPLIED
    kernel_work = kernel_work_line(conntrack_buckets(), fifo, cfg.control.rate_hz)
    if kernel_work is not None:
        print(f"  kernel work     {kernel_work}", flush=True)
    wake = service.choose_tick_wait(fifo)
    print(f"  tick wait       {wake}", flush=True)
    if cfg.robot.backend == "mujoco":
        describe = getattr(service.hal, "describe", None)
        where = "inside each tick" if describe is None else describe()
        print(f"  physics         MuJoCo steps {where}  [robot.sim]", flush=True)
    print(f"  QP solver       {service.core.control.solver_line()}  [control]", flush=True)
    if view_proc is not None:
        print(f"  operator view   {view_proc.url}  (perception process, pid {view_proc.pid})")
    # The first tick after the children's start-up (imports, renderer, sockets: seconds of
    # CPU on both cores), not beside it; the arms are not commanded meanwhile.
    children = [c for c in (view_proc, demo_proc) if c is not None]
    for child in await wait_all_ready(children, READY_TIMEOUT, service.stop_requested):
        print(
            f"cafe: {child.name} did not finish starting up within {READY_TIMEOUT:g} s; "
            "the control loop starts anyway",
            flush=True,
        )
    try:
        await service.main_loop(duration)
    finally:
        for child in (demo_proc, view_proc):
            if child is not None:
                await child.stop()
    print(service.status_line(), flush=True)
    print(f"cafe: {service.stats.late.line()}", flush=True)
    physics = getattr(service.hal, "summary_line", None)
    if physics is not None:
        print(f"cafe: {physics()}", flush=True)
    print("cafe: stopped (arms held)", flush=True)
    return service.exit_code


def serve(
    cfg: CafeConfig,
    *,
    demo: bool = False,
    viewer: bool = False,
    duration: float | None = None,
    view: bool = True,
    record: tuple[str, str | None] | None = None,
) -> int:
    """Run `cafe serve` (`record`: (dataset folder, task) to record episodes); raises
    `ConfigError` (one line) for a start-up failure the
    config can fix, before the robot model is built where it can be checked early."""
    check_network(cfg.network)
    validate_cpu(cfg.service.cpu)
    try:
        import uvloop
    except ImportError:  # pragma: no cover - uvloop is a dependency; keep asyncio usable
        return asyncio.run(_serve(cfg, demo, viewer, duration, view, record))
    return uvloop.run(_serve(cfg, demo, viewer, duration, view, record))
