"""Datagram-level checks shared by every decoder."""

from __future__ import annotations

from cafe.errors import ProtocolError


class OversizedDatagram(ProtocolError):
    """A datagram longer than `network.max_datagram` (counted as bad and as oversized)."""


def check_size(data: bytes, max_size: int | None) -> None:
    """Raise `OversizedDatagram` if `len(data)` exceeds `max_size` [bytes] (None = no limit)."""
    if max_size is not None and len(data) > max_size:
        raise OversizedDatagram(f"datagram of {len(data)} bytes exceeds {max_size}")


def as_bytes(data) -> bytes | memoryview:
    """Accept bytes, bytearray or memoryview; anything else is a protocol error."""
    if isinstance(data, bytes | bytearray | memoryview):
        return data
    raise ProtocolError(f"expected bytes, got {type(data).__name__}")
