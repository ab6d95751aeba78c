"""UDP intake of the service: raw non-blocking sockets drained in bulk, bounded work.

Each stream (pose, controller) is one `UdpStream`: a bound non-blocking socket with an
event-loop reader. When the socket becomes readable the reader drains it with
`recvmsg`/`recvfrom` (at most `DRAIN_CAP` datagrams per wake-up), admits each datagram by
its source address first (source lock, allowlist: a foreign flood costs no decoding),
drops what its first bytes already rule out (`PoseIntake.prefilter`: MVN messages of other
types or characters, repeats of the newest sample) and queues the rest, newest last, in a
bounded queue (`keep`). Decoding is budgeted:
at most `decode_budget` datagrams per stream per control period (`new_period()` is called
after every control tick and refills it); a datagram pushed out of the full queue by a
newer one is counted as superseded. Of the complete samples decoded in one batch only the
newest is handed on (pose stream). So whatever arrives, a stream costs at most
`DRAIN_CAP` receives per wake-up and `decode_budget` decodes per period, and under a
flood the newest input wins. With a `slack` (the control task's, `ControlTask.slack`) a
batch is decoded on arrival only if the time left before the next tick fits the recent
cost of a decode (`decode_cost`); otherwise it waits, with its arrival time, for the
service's next tick, which decodes it first (`deferred`, `deferred_waiting`).

The streams know nothing of the service: they get the pipeline (`cafe.io.intake`) and a
callback `deliver(result, now)`. Kernel drops are read from Linux's SO_RXQ_OVFL
ancillary data where available.
"""

from __future__ import annotations

import asyncio
import collections
import errno
import socket
import struct
import sys
from collections.abc import Callable

from cafe.errors import CafeError
from cafe.io.counters import Counters
from cafe.service.slack import CostEstimate

DRAIN_CAP = 64
"""Datagrams received per reader wake-up at most (~0.3 ms; then the loop gets control back,
the rest wait in the kernel buffer for the next wake-up)."""
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40 if sys.platform.startswith("linux") else None)
"""Linux: ask for the socket's cumulative drop count with every datagram."""
_U32 = struct.Struct("=I")


class BindError(CafeError):
    """A UDP socket could not be bound (address in use, not local, unresolvable)."""


def open_udp_socket(host: str, port: int, rcvbuf_bytes: int, what: str) -> socket.socket:
    """A bound, non-blocking UDP socket on (host, port) with the receive buffer asked for.

    Raises `BindError` naming the address (and who may hold it) instead of an OSError.
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise BindError(f"network.host: cannot resolve '{host}' ({exc})") from None
    family, _, proto, _, addr = infos[0]
    sock = socket.socket(family, socket.SOCK_DGRAM, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf_bytes))
        if SO_RXQ_OVFL is not None:
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            except OSError:
                pass
        sock.bind(addr)
    except OSError as exc:
        sock.close()
        hint = " (another cafe serve? see `ss -ulpn`)" if exc.errno == errno.EADDRINUSE else ""
        raise BindError(f"{what}: cannot bind UDP {host}:{port}: {exc.strerror}{hint}") from None
    sock.setblocking(False)
    return sock


class UdpStream:
    """One UDP input stream: drain in bulk, admit by source, decode within a budget.

    Args:
        sock: a bound non-blocking UDP socket (`open_udp_socket`); owned from now on.
        pipeline: `cafe.io.intake.PoseIntake` or `ControllerIntake` (admit + decode).
        deliver: called as `deliver(result, now)` for decoded results that are not None.
        counters: where superseded and kernel-dropped datagrams are counted.
        superseded_field: the `Counters` field for superseded datagrams of this stream.
        clock: the service's monotonic clock [s].
        decode_budget: decodes per control period at most.
        keep: admitted datagrams waiting to be decoded at most (older ones superseded).
        newest_only: hand on only the newest result of a batch (the pose stream; the
            controller stream delivers every result, so no button edge is lost).
        on_superseded_result: called once per result dropped by `newest_only`.
        max_datagram: `network.max_datagram` [bytes]; one byte more is received, so a
            longer datagram arrives truncated, one byte too long, and is counted as
            oversized by the decoder (no 64 KiB buffer per receive).
        slack: `ControlTask.slack`: decode on arrival only where it fits before the tick.
        name, activity: told `activity(name, start, end)` of every receive and decode
            (`LateTickLog.activity`: which work made a tick late).
    """

    def __init__(
        self,
        sock: socket.socket,
        pipeline,
        deliver: Callable[[object, float], None],
        counters: Counters,
        superseded_field: str,
        clock: Callable[[], float],
        *,
        decode_budget: int = 8,
        keep: int = 8,
        newest_only: bool = False,
        on_superseded_result: Callable[[], None] | None = None,
        max_datagram: int = 65507,
        slack: Callable[[float], float] | None = None,
        name: str = "datagrams",
        activity: Callable[[str, float, float], None] | None = None,
    ) -> None:
        self.sock = sock
        self.pipeline = pipeline
        self.deliver = deliver
        self.counters = counters
        self._superseded_field = superseded_field
        self.clock = clock
        self.decode_budget = int(decode_budget)
        self._budget = self.decode_budget
        self._queue: collections.deque = collections.deque()
        self._keep = max(1, int(keep))
        self._newest_only = newest_only
        self._on_superseded_result = on_superseded_result
        self._bufsize = int(max_datagram) + 1
        self._ovfl = SO_RXQ_OVFL is not None
        self._kernel_drops_seen = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self.port: int = sock.getsockname()[1]
        self.rcvbuf_bytes: int = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        """Receive buffer the kernel granted [bytes] (Linux reports twice the usable size)."""
        self._slack = slack
        self.name = name
        self._activity = activity
        self.decode_cost = CostEstimate()
        """Recent cost of decoding and delivering one batch [s] (`cafe.service.slack`)."""
        self.deferred = 0
        """Batches left for the next tick (its start decodes them, so that it uses them):
        they arrived when the slack before it was shorter than `decode_cost`, and decoding
        them then would have made the tick late."""

    # ----------------------------------------------------------------- lifecycle
    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        loop.add_reader(self.sock.fileno(), self._on_readable)

    def close(self) -> None:
        """Stop reading and close the socket (idempotent)."""
        if self._loop is not None and self.sock.fileno() >= 0:
            self._loop.remove_reader(self.sock.fileno())
        self._queue.clear()
        self.sock.close()

    # ----------------------------------------------------------------- hot path
    def _on_readable(self) -> None:
        now = self.clock()
        self._receive(now)
        if self._activity is not None:
            self._activity(self.name, now, self.clock())

    def _receive(self, now: float) -> None:
        sock = self.sock
        admit = self.pipeline.admit
        prefilter = getattr(self.pipeline, "prefilter", None)
        queue = self._queue
        keep = self._keep
        bufsize = self._bufsize
        superseded = 0
        for _ in range(DRAIN_CAP):  # (datagram, arrival time) pairs
            try:
                if self._ovfl:
                    data, anc, _flags, addr = sock.recvmsg(bufsize, 64)
                    if anc:
                        self._kernel_drops(anc)
                else:
                    data, addr = sock.recvfrom(bufsize)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable reported on the socket
                continue
            if not admit(addr, now) or (prefilter is not None and not prefilter(data)):
                continue
            if len(queue) == keep:
                queue.popleft()
                superseded += 1
            queue.append((data, now))
        if superseded:
            setattr(
                self.counters,
                self._superseded_field,
                getattr(self.counters, self._superseded_field) + superseded,
            )
        if not queue:
            return
        # Decode now only if that cannot delay the next control tick; otherwise at its start
        # (the service's tick calls `process()`), with the datagrams' own arrival times.
        if self._slack is None or self._slack(self.clock()) >= self.decode_cost.value:
            self.process()
        else:
            self.deferred += 1

    def _kernel_drops(self, anc) -> None:
        for level, kind, payload in anc:
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(payload) >= 4:
                total = _U32.unpack_from(payload)[0]
                if total > self._kernel_drops_seen:
                    self.counters.kernel_dropped += total - self._kernel_drops_seen
                    self._kernel_drops_seen = total

    def process(self) -> None:
        """Decode waiting datagrams while the period's budget lasts; hand results on, each
        with its datagram's arrival time."""
        queue = self._queue
        if not queue or self._budget <= 0:
            return
        t0 = self.clock()
        decode = self.pipeline.decode
        newest = None
        newest_t = 0.0
        while queue and self._budget > 0:
            self._budget -= 1
            data, arrival = queue.popleft()
            result = decode(data, arrival)
            if not result:
                continue
            if self._newest_only:
                if newest is not None and self._on_superseded_result is not None:
                    self._on_superseded_result()
                newest, newest_t = result, arrival
            else:
                self.deliver(result, arrival)
        if newest is not None:
            self.deliver(newest, newest_t)
        t1 = self.clock()
        self.decode_cost.add(t1 - t0)
        if self._activity is not None:
            self._activity(self.name, t0, t1)

    @property
    def deferred_waiting(self) -> bool:
        """Datagrams wait that this period's budget may still decode (the service's tick
        decodes them before the controllers: they arrived without slack for it)."""
        return bool(self._queue) and self._budget > 0

    def new_period(self) -> None:
        """A control tick ran: refill the decode budget and decode what waits."""
        self._budget = self.decode_budget
        if self._queue:
            self.process()
