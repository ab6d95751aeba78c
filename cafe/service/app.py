"""`cafe serve`: run the service on uvloop until Ctrl-C (or `--duration`)."""

from __future__ import annotations

import asyncio

from cafe.config import CafeConfig


async def _serve(cfg: CafeConfig, demo: bool, viewer: bool, duration: float | None) -> int:
    from cafe.service.demo import DemoOperator
    from cafe.service.service import Service, print_banner

    service = Service(cfg, viewer=viewer)
    await service.startup()
    service.install_signal_handlers()
    print_banner(service, demo)
    if demo:
        operator = DemoOperator(cfg.network.host, service.pose_port, service.controller_port)
        service.add_task(operator.run(service.clock), "demo")
    await service.main_loop(duration)
    print(service.status_line(), flush=True)
    print("cafe: stopped (arms held)", flush=True)
    return service.exit_code


def serve(
    cfg: CafeConfig, *, demo: bool = False, viewer: bool = False, duration: float | None = None
) -> int:
    try:
        import uvloop
    except ImportError:  # pragma: no cover - uvloop is a dependency; keep asyncio usable
        return asyncio.run(_serve(cfg, demo, viewer, duration))
    return uvloop.run(_serve(cfg, demo, viewer, duration))
