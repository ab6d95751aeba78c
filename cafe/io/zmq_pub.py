"""The ZeroMQ PUB socket of the service (topics `anchors` and `state`, SPEC.md §7)."""

from __future__ import annotations

import zmq

from cafe.errors import CafeError
from cafe.io.messages import encode_pub


class PublisherError(CafeError):
    """The PUB socket cannot be bound (bad endpoint, address in use)."""


class Publisher:
    """Owns one PUB socket bound to `endpoint` (e.g. "tcp://127.0.0.1:5556"; a port of
    `*` binds a free port, see `endpoint`).

    Sending never blocks: linger 0, a small send high-water mark, `NOBLOCK`; a message
    that cannot be queued is dropped and counted in `dropped`. (Slow subscribers are
    handled by ZeroMQ itself, which drops silently for them at the HWM.)
    """

    def __init__(self, endpoint: str, sndhwm: int = 8) -> None:
        self._sock = zmq.Context.instance().socket(zmq.PUB)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.SNDHWM, sndhwm)
        try:
            self._sock.bind(endpoint)
        except zmq.ZMQError as exc:
            self._sock.close(linger=0)
            raise PublisherError(f"cannot bind ZeroMQ PUB to '{endpoint}': {exc}") from None
        self.endpoint: str = self._sock.getsockopt_string(zmq.LAST_ENDPOINT)
        """The bound endpoint with the actual port."""
        self.sent = 0
        self.dropped = 0
        """Messages not queued (full queue, or sent after `close`) [count]."""

    @property
    def closed(self) -> bool:
        return self._sock.closed

    def send(self, topic: str, obj, *, plain: bool = False) -> bool:
        """Encode and publish one message; returns False (and counts) if it was dropped.
        Raises `ProtocolError` if `obj` cannot be encoded. `plain`: see `encode_pub`."""
        data = encode_pub(topic, obj, plain=plain)
        if self._sock.closed:
            self.dropped += 1
            return False
        try:
            self._sock.send(data, zmq.NOBLOCK)
        except zmq.Again:
            self.dropped += 1
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        """Close the socket (idempotent; the shared context is left to the process)."""
        if not self._sock.closed:
            self._sock.close(linger=0)

    def __enter__(self) -> Publisher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
