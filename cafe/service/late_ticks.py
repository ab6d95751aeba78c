"""Why a control tick started late: each late tick is attributed to one cause.

Between two ticks the control task sleeps, wakes `lead` before the deadline, yields to the
event loop (datagrams, the publisher's jobs) until its final busy-wait and spins to the
deadline (`cafe.service.control_loop`). It marks the wake-up, the start of the busy-wait and
the start and end of each tick with the loop thread's CPU time (`time.thread_time`, ns;
getrusage's times are tick-based) and context-switch counts (getrusage(RUSAGE_THREAD),
Linux). A tick more than `threshold` late (default 100 µs) is explained from them.

If the previous tick ended after this deadline and had itself started late but taken no
longer than a period, its lateness carried over: this tick gets its cause and culprit
(`carried`). Otherwise, if the previous tick ended after this deadline, it is that tick's
fault: `OVERRUN` if its own CPU time ran past the deadline, else (it would have ended in
time without the time it spent off the CPU) the off-CPU cause below, with the culprit
"previous tick". Else the lateness L splits into three shares and the largest names the
cause:

- still asleep after the deadline (`WAKEUP`: the timer, an idle vCPU waking up, another task
  on the CPU), less any named work that ran then (the wake-up waited behind it);
- off the CPU after the wake-up (wall − thread CPU time while yielding; any time past the
  deadline in the busy-wait), by the context switches over that time: none at all is
  `STOLEN` (the hypervisor ran another guest on this vCPU: steal time, which the thread's
  CPU clock excludes — measured on this project's VMs — or interrupts), an involuntary one
  `PREEMPTED` (the OS ran another task there), a voluntary one `BLOCKED` (a wait for
  another thread of the process: the physics worker, the GIL; the yields and the busy-wait
  never block by themselves);
- on the CPU after the wake-up (`LOOP_WORK`): a callback sharing the loop thread ran over
  the deadline, named after the work that overlapped the busy-wait window and the lateness
  the longest (`activity()`: the publisher's jobs, the intake's receives and decodes) or
  "unnamed" (another callback).

The split says who took the time: the host (`STOLEN`: nothing inside the VM helps), this
machine's other tasks (`WAKEUP`, `PREEMPTED`: an isolated core and real-time priority),
another thread of the process (`BLOCKED`), or the loop thread's own work (`OVERRUN`,
`LOOP_WORK`: cheaper code, later work).

Pure bookkeeping: times come in as arguments, the CPU clock and the switch counter are
injectable, so tests drive every case with numbers. ~5 µs per tick (system calls at the
wake-up, the busy-wait and the tick's end, all in its slack, and one thread-CPU read of
~1 µs as a tick starts); the attribution itself runs only for late ticks.
"""

from __future__ import annotations

import collections
import enum
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass

_RUSAGE_THREAD = getattr(resource, "RUSAGE_THREAD", None)


def thread_switches() -> tuple[int, int]:
    """(voluntary, involuntary) context switches of the calling thread so far (Linux)."""
    ru = resource.getrusage(_RUSAGE_THREAD)
    return (ru.ru_nvcsw, ru.ru_nivcsw)


class LateCause(enum.Enum):
    """What took the time a late tick lost (module docstring)."""

    OVERRUN = "overrun"
    """The previous tick's own CPU time ran past this deadline: the controllers."""
    WAKEUP = "wakeup"
    """The control task's sleep returned late (timer / idle-CPU wake-up, a busy CPU)."""
    STOLEN = "stolen"
    """Off the CPU without any context switch: the hypervisor ran something else on this
    vCPU (steal time; the thread's CPU clock excludes it) or interrupts did."""
    PREEMPTED = "preempted"
    """Off the CPU after an involuntary switch: the OS ran another task on it."""
    BLOCKED = "blocked"
    """Off the CPU after a voluntary switch: it waited for another thread of the process
    (the physics worker, the GIL, a lock)."""
    LOOP_WORK = "loop_work"
    """On the CPU: a callback sharing the loop thread ran over the deadline."""


@dataclass(slots=True)
class LateTick:
    """One late tick's account; times [s]."""

    deadline: float
    lateness: float
    """Start after the deadline, before any skipping of missed deadlines [s]."""
    missed: int
    """Deadlines this lateness skipped (counted in `LoopStats.missed_ticks`)."""
    cause: LateCause
    culprit: str
    """For `LOOP_WORK`: the named work that overlapped the deadline's window the longest
    ("unnamed" if none); "previous tick" where the previous tick ran past the deadline
    (`OVERRUN`, or the off-CPU cause inside it); otherwise ""."""
    asleep: float
    """Share of the lateness the task was still asleep (its wake-up came late) [s]."""
    off_cpu: float
    """Share spent off the CPU (after the wake-up, or inside the previous tick) [s]."""
    on_cpu: float
    """Share spent on the CPU in other work after the wake-up [s]."""
    involuntary: int
    voluntary: int
    """Context switches over the off-CPU share's interval: the yields and the busy-wait
    never block by themselves, so a voluntary one there is a wait for another thread."""
    carried: bool = False
    """The previous tick started late, ran no longer than a period, and ended past this
    deadline: the lateness carried over, and so do its cause and culprit."""


class LateTickLog:
    """Counts late ticks by cause and keeps the last `keep` of them (`records`).

    Driven by the control task — `woke(t)` when its sleep returns, `spinning(t)` when its
    busy-wait begins, `tick_start(deadline, start, missed)` and `tick_end(t)` around every
    tick — and by the work that shares the loop thread: `activity(name, t0, t1)`.
    `switches=None` (no getrusage(RUSAGE_THREAD): not Linux) counts any off-CPU time as
    preempted.
    """

    def __init__(
        self,
        threshold: float = 100e-6,
        *,
        hard_spin: float = 200e-6,
        period: float = 0.002,
        keep: int = 64,
        cpu_clock: Callable[[], float] = time.thread_time,
        switches: Callable[[], tuple[int, int]] | None = (
            thread_switches if _RUSAGE_THREAD is not None else None
        ),
    ) -> None:
        self.threshold = float(threshold)
        """Lateness above which a tick is attributed [s]."""
        self.hard_spin = float(hard_spin)
        """The control task's final busy-wait [s]: work overlapping it delays a tick."""
        self.period = float(period)
        """The control period [s] (`ControlTask` sets both)."""
        self._cpu = cpu_clock
        self._switches = switches if switches is not None else (lambda: (0, 0))
        self._know_switches = switches is not None
        self.records: collections.deque[LateTick] = collections.deque(maxlen=keep)
        self.late = {c: 0 for c in LateCause}
        """Late ticks (> threshold) by cause."""
        self.missed = {c: 0 for c in LateCause}
        """Missed deadlines by the cause of the late tick that skipped them."""
        self.culprits: collections.Counter[str] = collections.Counter()
        """`LOOP_WORK` late ticks by culprit."""
        self.in_tick = {c: 0 for c in LateCause}
        """Of `late`, those whose time was lost inside the previous tick (it ran past the
        deadline: `OVERRUN` always, the off-CPU causes where it waited or was switched out)."""
        self.carried = {c: 0 for c in LateCause}
        """Of `late`, those late only because the previous tick started late (`carried`)."""
        self.missed_at_start = 0
        """Deadlines missed before the first tick: nothing ran before it to blame (a
        start-up that took the loop's first periods, e.g. on a busy machine)."""
        self._prev: LateTick | None = None
        self._start = 0.0
        self._start_cpu = 0.0
        self._end: float | None = None
        self._end_cpu = 0.0
        self._end_sw = (0, 0)
        self._tick_cpu = 0.0
        self._tick_sw = (0, 0)
        self._woke: float | None = None
        self._woke_cpu = 0.0
        self._woke_sw = (0, 0)
        self._spun: float | None = None
        self._spun_cpu = 0.0
        self._spun_sw = (0, 0)
        self._work: list[tuple[str, float, float]] = []

    # ------------------------------------------------------------------ marks
    def woke(self, t: float) -> None:
        """The task's sleep returned at `t` [s]; it now yields to the loop until the
        busy-wait."""
        self._woke = t
        self._woke_cpu = self._cpu()
        self._woke_sw = self._switches()

    def spinning(self, t: float) -> None:
        """The task stopped yielding at `t` [s] and busy-waits for the deadline."""
        self._spun = t
        self._spun_cpu = self._cpu()
        self._spun_sw = self._switches()

    def tick_start(self, deadline: float, start: float, missed: int) -> LateTick | None:
        """A tick due at `deadline` starts at `start` [s], `missed` deadlines skipped:
        attributed (and returned) if it is more than `threshold` late."""
        rec = None
        if start - deadline > self.threshold:
            if self._end is not None:
                rec = self._record(deadline, start, missed)
            else:  # the first tick: no interval before it to attribute
                self.missed_at_start += missed
        self._prev = rec
        self._start = start
        self._start_cpu = self._cpu()
        return rec

    def tick_end(self, t: float) -> None:
        """The tick ended at `t` [s]: its own CPU time and switches are kept (a late next
        tick may be its fault), and the next interval starts."""
        since = self._spun_sw if self._spun is not None else self._end_sw
        self._end = t
        self._end_cpu = self._cpu()
        self._end_sw = self._switches()
        self._tick_cpu = self._end_cpu - self._start_cpu
        self._tick_sw = (self._end_sw[0] - since[0], self._end_sw[1] - since[1])
        self._woke = None
        self._spun = None
        self._work.clear()

    def activity(self, name: str, t0: float, t1: float) -> None:
        """Work called `name` ran on the loop thread from `t0` to `t1` [s]."""
        if self._end is not None and len(self._work) < 256:  # bounded if no tick ends
            self._work.append((name, t0, t1))

    # ------------------------------------------------------------------ verdict
    def _record(self, deadline: float, start: float, missed: int) -> LateTick:
        rec = self._attribute(deadline, start, start - deadline, missed)
        self.late[rec.cause] += 1
        self.missed[rec.cause] += missed
        if rec.cause is LateCause.LOOP_WORK:
            self.culprits[rec.culprit] += 1
        if rec.carried:
            self.carried[rec.cause] += 1
        elif rec.culprit == "previous tick":
            self.in_tick[rec.cause] += 1
        self.records.append(rec)
        return rec

    def _off_cause(self, vol: int, invol: int) -> LateCause:
        if invol > 0 or not self._know_switches:
            return LateCause.PREEMPTED
        return LateCause.BLOCKED if vol > 0 else LateCause.STOLEN

    def _attribute(self, deadline: float, start: float, lateness: float, missed: int):
        cpu = self._cpu()
        vol, invol = self._switches()
        if self._end >= deadline:
            # The previous tick ran past this deadline. If it started late and took no
            # longer than a period, it would have ended in time: its lateness carried over.
            wall = self._end - self._start
            prev = self._prev
            if prev is not None and wall <= self.period:
                return LateTick(
                    deadline, lateness, missed, prev.cause, prev.culprit, 0.0, 0.0, 0.0,
                    0, 0, carried=True,
                )  # fmt: skip
            # Otherwise its own CPU time is to blame, unless it would have ended in time
            # without the time it spent off the CPU.
            overrun = self._end - deadline
            off = max(0.0, wall - self._tick_cpu)
            d_vol, d_invol = self._tick_sw
            if off >= overrun:
                cause = self._off_cause(d_vol, d_invol)
            else:
                cause = LateCause.OVERRUN
            shares = (0.0, min(off, lateness), 0.0)
            return LateTick(
                deadline, lateness, missed, cause, "previous tick", *shares, d_invol, d_vol
            )
        slept = self._woke is not None
        if slept:
            woke, woke_cpu, woke_sw = self._woke, self._woke_cpu, self._woke_sw
        else:  # no sleep (behind schedule): from the end of the previous tick
            woke, woke_cpu, woke_sw = self._end, self._end_cpu, self._end_sw
        spun, spun_cpu = (start, cpu) if self._spun is None else (self._spun, self._spun_cpu)
        # The lateness in three shares. (1) Still asleep after the deadline, less named
        # work that ran then (the task's wake-up callback waited behind it).
        asleep = min(lateness, max(0.0, woke - deadline)) if slept else 0.0
        named_asleep = min(asleep, self._overlap(deadline, woke)[1])
        asleep -= named_asleep
        # (2) Yielding to the loop after the wake-up: the part past the deadline was spent
        # in callbacks (on the CPU) or off it (wall − thread CPU time of that phase).
        yielding = max(0.0, spun - max(deadline, woke))
        yield_off = min(yielding, max(0.0, (spun - woke) - (spun_cpu - woke_cpu)))
        # (3) The final busy-wait never passes the deadline on a CPU: past it, off the CPU.
        spin_late = max(0.0, start - max(deadline, spun))
        off = yield_off + spin_late
        on = yielding - yield_off + named_asleep
        d_vol, d_invol = vol - woke_sw[0], invol - woke_sw[1]
        culprit = ""
        if asleep >= off and asleep >= on:
            cause = LateCause.WAKEUP
        elif off >= on:
            cause = self._off_cause(d_vol, d_invol)
        else:
            cause = LateCause.LOOP_WORK
            culprit = self._overlap(deadline - self.hard_spin, start)[0]
        return LateTick(deadline, lateness, missed, cause, culprit, asleep, off, on, d_invol, d_vol)

    def _overlap(self, t0: float, t1: float) -> tuple[str, float]:
        """The named work that overlapped [t0, t1] the longest, and for how long [s]."""
        best, overlap = "unnamed", 0.0
        for name, a, b in self._work:
            o = min(b, t1) - max(a, t0)
            if o > overlap:
                best, overlap = name, o
        return best, overlap

    # ------------------------------------------------------------------ report
    def reset(self) -> None:
        """Forget the counts and records (e.g. after a benchmark's warm-up); keeps the marks."""
        self.records.clear()
        self.late = {c: 0 for c in LateCause}
        self.missed = {c: 0 for c in LateCause}
        self.in_tick = {c: 0 for c in LateCause}
        self.carried = {c: 0 for c in LateCause}
        self.culprits.clear()
        self.missed_at_start = 0

    def total(self) -> int:
        return sum(self.late.values())

    def as_dict(self) -> dict:
        """Counts for reports (`bench/loop.py --json`)."""
        return {
            "threshold_us": self.threshold * 1e6,
            "late": {c.value: n for c, n in self.late.items()},
            "missed": {c.value: n for c, n in self.missed.items()},
            "in_previous_tick": {c.value: n for c, n in self.in_tick.items()},
            "carried": {c.value: n for c, n in self.carried.items()},
            "loop_work_culprits": dict(self.culprits.most_common()),
            "missed_at_start": self.missed_at_start,
        }

    def line(self) -> str:
        """One line for `cafe serve`'s exit: how many ticks were late and why."""
        return describe(self.as_dict())


def describe(counts: dict) -> str:
    """`LateTickLog.as_dict()` as one line: "N ticks more than 100 us late, M missed —
    preempted a (b missed); loop_work c: state d, …"."""
    late, missed = counts["late"], counts["missed"]
    head = f"{sum(late.values())} ticks more than {counts['threshold_us']:.0f} us late"
    parts = []
    for cause, n in late.items():
        if not n:
            continue
        notes = [f"{missed[cause]} missed"] if missed[cause] else []
        in_tick = counts.get("in_previous_tick", {}).get(cause, 0)
        if in_tick and cause != LateCause.OVERRUN.value:
            notes.append(f"{in_tick} in the previous tick")
        carried = counts.get("carried", {}).get(cause, 0)
        if carried:
            notes.append(f"{carried} carried over")
        part = f"{cause} {n}" + (f" ({', '.join(notes)})" if notes else "")
        culprits = counts["loop_work_culprits"]
        if cause == LateCause.LOOP_WORK.value and culprits:
            part += ": " + ", ".join(f"{k} {v}" for k, v in list(culprits.items())[:4])
        parts.append(part)
    at_start = counts.get("missed_at_start", 0)
    if at_start:
        parts.append(f"{at_start} missed before the first tick")
    if not parts:
        return head
    return f"{head}, {sum(missed.values()) + at_start} missed — " + "; ".join(parts)
