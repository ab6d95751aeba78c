"""UDP intake: asyncio datagram protocols around the pure `cafe.io.intake` pipelines.

Event-driven: each datagram is decoded, counted and — if valid — handed to the service
(retargeting happens right here, on every new sample). Nothing raised by bad input
reaches the event loop.
"""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING

from cafe.io import intake

if TYPE_CHECKING:
    from cafe.service.service import Service


class PoseIntake(asyncio.DatagramProtocol):
    """Pose datagrams (Xsens MVN type 02 or native JSON) on `network.pose_port`."""

    def __init__(self, service: Service) -> None:
        self.service = service
        self.pipeline = intake.PoseIntake(service.cfg.network, service.counters)

    def datagram_received(self, data: bytes, addr) -> None:
        now = self.service.clock()
        sample = self.pipeline.handle(data, addr, now)
        if sample is not None and sample.poses:
            self.service.on_hands(sample.poses, now)

    def error_received(self, exc: Exception) -> None:  # ICMP errors etc.: nothing to do
        pass


class ControllerIntake(asyncio.DatagramProtocol):
    """VR-controller JSON datagrams on `network.controller_port`."""

    def __init__(self, service: Service) -> None:
        self.service = service
        self.pipeline = intake.ControllerIntake(
            service.cfg.network, service.cfg.controller, service.counters
        )

    def datagram_received(self, data: bytes, addr) -> None:
        now = self.service.clock()
        sides = self.pipeline.handle(data, addr, now)
        if sides:
            self.service.on_controller(sides, now)

    def error_received(self, exc: Exception) -> None:
        pass
