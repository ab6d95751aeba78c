"""Source locking of a UDP stream (SPEC.md §8).

A stream is locked to its first sender (address, port) until that sender has been silent
for `timeout` seconds; datagrams from anyone else meanwhile are rejected and counted. An
optional allowlist restricts which addresses may send at all.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable

from cafe.errors import ConfigError

Address = tuple  # (host, port) or the 4-tuple of an IPv6 socket


def _ip(host: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        ip = ipaddress.ip_address(host.split("%", 1)[0])
    except (ValueError, AttributeError):
        return None
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        return ip.ipv4_mapped
    return ip


class SourceLock:
    """Locks a stream to one sender.

    `allowlist`: IP addresses or networks (e.g. "192.168.1.0/24"); empty = any address.
    An IPv4-mapped IPv6 source (::ffff:a.b.c.d) is matched as a.b.c.d.
    `timeout` [s]: the lock is released once the locked sender has sent nothing for longer
    than this. Every datagram of the locked sender (valid or not) refreshes the lock.
    """

    def __init__(self, allowlist: Iterable[str] = (), timeout: float = 1.0) -> None:
        if not timeout > 0:
            raise ConfigError(f"source lock timeout must be positive, got {timeout}")
        self.timeout = float(timeout)
        nets = []
        for entry in allowlist:
            try:
                nets.append(ipaddress.ip_network(str(entry), strict=False))
            except ValueError:
                raise ConfigError(f"network.allowlist: '{entry}' is not an IP address") from None
        self._allow = tuple(nets)
        self._locked: tuple[str, int] | None = None
        self._last_seen = 0.0
        self.rejected = 0
        """Datagrams refused (other sender while locked, or not allowlisted) [count]."""
        self.generation = 0
        """Incremented every time the lock is taken by a sender; a change tells the
        caller to reset per-sender decoder state (reassembler, button history)."""

    @property
    def locked(self) -> tuple[str, int] | None:
        """The (address, port) the stream is locked to, if any (may have timed out)."""
        return self._locked

    def allowed(self, host: str) -> bool:
        """Whether `host` passes the allowlist."""
        if not self._allow:
            return True
        ip = _ip(host)
        return ip is not None and any(ip in net for net in self._allow)

    def accept(self, addr: Address, now: float) -> bool:
        """Whether to accept a datagram from `addr` arriving at monotonic time `now` [s]."""
        try:
            key = (str(addr[0]), int(addr[1]))
        except (TypeError, ValueError, IndexError):
            key = None
        if key is None or not self.allowed(key[0]):
            self.rejected += 1
            return False
        if key == self._locked:
            self._last_seen = max(self._last_seen, now)
            return True
        if self._locked is None or now - self._last_seen > self.timeout:
            self._locked = key
            self._last_seen = now
            self.generation += 1
            return True
        self.rejected += 1
        return False

    def release(self) -> None:
        """Unlock now (the next sender takes the stream)."""
        self._locked = None
