"""`python -m cafe.perception`: the perception process (started by `cafe serve`).

    python -m cafe.perception [--config PATH] [--zmq ENDPOINT] [--parent-pid PID] [--ready-fd N]

Lowers its own priority (`vis.stream.nice`) before anything else starts a thread, builds
the camera source and the web server, prints `cafe view: http://HOST:PORT/` on stdout once
the page is being served (then one byte to `--ready-fd`: the service starts its control
loop after its children's start-up, `cafe.child_process`), and runs until SIGINT/SIGTERM
or until its parent exits.
Errors derived from `CafeError` print one line on stderr (exit 2 for a config error, 1
otherwise).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
import sys

from cafe.child_process import avoid_cpu, signal_ready
from cafe.config import CafeConfig, load_config
from cafe.errors import CafeError, ConfigError
from cafe.perception.process import PerceptionProcess
from cafe.perception.sources import CameraSource, MujocoRenderSource
from cafe.priority import lower_priority


def make_source(cfg: CafeConfig) -> CameraSource:
    """The camera source named by `vis.stream.source` (only `mujoco` today)."""
    if cfg.vis.stream.source == "mujoco":
        os.environ.setdefault("MUJOCO_GL", "egl")
        return MujocoRenderSource(cfg)
    raise ConfigError(f"vis.stream.source: unknown camera source {cfg.vis.stream.source!r}")


def hello_message(cfg: CafeConfig, source: CameraSource) -> dict:
    """What the page learns on connect: cameras, the vis settings, the stream settings."""
    vis = cfg.vis
    return {
        "v": 1,
        "cameras": {name: info.as_dict() for name, info in source.info().items()},
        "vis": {
            "layout": vis.layout,
            "f_w": vis.f_w,
            "f_e": vis.f_e,
            "scale": vis.scale,
            "offset": {s: vis.offset_for(s) for s in ("left", "right")},
            "fixed_u": {s: list(v) for s, v in vis.fixed_u.items()},
        },
        "rate_hz": vis.stream.rate_hz,
        "stale_after": vis.stream.stale_after,
    }


def make_recording(cfg: CafeConfig, source: CameraSource, root: str, task: str, auto: bool):
    """The recorder and its session for `--record` (issue #15; docs/recording.md)."""
    from cafe.record import DatasetRecorder, EpisodeContext, RecordingSession

    cams = {name: (info.height, info.width) for name, info in source.info().items()}
    rec = DatasetRecorder(
        root,
        fps=max(1, round(cfg.vis.stream.rate_hz)),
        cameras=cams,
        context=EpisodeContext.from_config(cfg),
    )
    return RecordingSession(rec, task, auto=auto)


async def _run(
    cfg: CafeConfig, endpoint: str, parent_pid: int | None, record=None, ready_fd=None
) -> int:
    from cafe.perception.server import ViewServer

    st = cfg.vis.stream
    source = make_source(cfg)
    server = ViewServer(st.host, st.port, hello_message(cfg, source))
    session = None
    if record is not None:
        session = make_recording(cfg, source, *record)

        def on_command(msg: dict) -> dict | None:
            if "record" not in msg:
                return None
            success = msg.get("success")
            success = success if isinstance(success, bool) else None
            return {"type": "record", **session.command(str(msg["record"]), success)}

        def publish_record_status(_frame) -> None:
            server.broadcast({"type": "record", **session.status()})

        server.on_command = on_command
        server.broadcast({"type": "record", **session.status()})
    consumers = [server.publish]
    demand = [lambda: server.clients > 0]
    if session is not None:
        # the session reads its triggers (thumbstick counter, demo engagement) from the
        # frames' state, so frames are produced all the time while recording is armed
        consumers += [session.on_frame, publish_record_status]
        demand.append(lambda: True)
    proc = PerceptionProcess(
        cfg,
        endpoint,
        source,
        consumers=consumers,
        status_listeners=[server.set_status],
        demand=demand,
    )
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGTERM, proc.request_stop)
    if parent_pid is None:
        loop.add_signal_handler(signal.SIGINT, proc.request_stop)
    else:  # started by `cafe serve`: the terminal's Ctrl-C is the service's to handle
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    await server.start()

    def ready() -> None:
        print(f"cafe view: {server.url}", flush=True)
        signal_ready(ready_fd)  # the service's control loop may start now

    try:
        await proc.run(parent_pid, ready=ready)
    finally:
        if session is not None:
            await session.aclose()  # save (or, for the demo, discard) the open episode
        await server.stop()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cafe.perception", description=__doc__)
    parser.add_argument(
        "--config", default=None, help="YAML/JSON config (default: shipped; -: standard input)"
    )
    parser.add_argument("--zmq", default=None, help="service PUB endpoint (default: config)")
    parser.add_argument("--parent-pid", type=int, default=None, help="exit when it exits")
    parser.add_argument(
        "--nice", type=int, default=None, help="niceness already applied by the launcher"
    )
    parser.add_argument("--record", default=None, help="record episodes into this dataset")
    parser.add_argument("--task", default=None, help="task text of recorded episodes")
    parser.add_argument(
        "--auto", action="store_true", help="episodes follow the arms' engagement (demo)"
    )
    parser.add_argument(
        "--ready-fd", type=int, default=None, help="write one byte here once started up"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s", stream=sys.stderr)
    try:
        cfg = load_config(args.config)
        if args.nice is None:
            lower_priority(cfg.vis.stream.nice)  # before any thread exists: threads inherit it
        avoid_cpu(getattr(cfg.service, "cpu", None))
        record = None
        if args.record:
            record = (args.record, args.task or "teleoperation demonstration", args.auto)
        endpoint = args.zmq or cfg.network.zmq_pub
        return asyncio.run(_run(cfg, endpoint, args.parent_pid, record, args.ready_fd))
    except ConfigError as exc:
        print(f"cafe view: {exc}", file=sys.stderr)
        return 2
    except CafeError as exc:
        print(f"cafe view: error: {exc}", file=sys.stderr)
        return 1
