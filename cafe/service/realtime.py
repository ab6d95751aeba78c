"""Real-time isolation of the control loop, as on a robot PC (`service.realtime`,
`service.rt_priority`, `service.cpu`).

Three independent measures, each applied where the OS permits and otherwise reported,
never raised:

- SCHED_FIFO at `rt_priority` for the calling thread (the loop thread) only: threads
  started before (ZeroMQ's I/O thread) keep their normal priority, and
  SCHED_RESET_ON_FORK makes threads and processes started later (a perception process)
  start at normal priority too, instead of competing with the loop;
- `mlockall(MCL_CURRENT | MCL_FUTURE)`, so no page of the process is ever paged out or
  faulted in from disk during a tick. Attempted only where the lock limit cannot bite
  later (root, CAP_IPC_LOCK or an unlimited RLIMIT_MEMLOCK): with a finite limit,
  MCL_FUTURE would make allocations beyond it fail in the middle of a run;
- pinning the calling thread to one CPU (`sched_setaffinity`).

`apply_realtime` runs them once at start-up and returns a `RealtimeReport`; the shell
prints `report.line()`. With `service.realtime: false` the line says whether SCHED_FIFO
would have been granted (`fifo_permitted`, asked without trying): on a robot PC set up for
it, the one setting that keeps the kernel's own periodic work off the loop is then a
config change away (docs/benchmarks.md, "thirteenth pass": on the 2-core Zen 5 VM it
removed the `preempted` late ticks of a 10-minute `cafe serve --demo`). Nothing here
keeps state.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import enum
import os
import platform
import resource
from dataclasses import dataclass

from cafe.errors import ConfigError

CAP_IPC_LOCK, CAP_SYS_NICE = 14, 23
"""Linux capability bits (linux/capability.h)."""


PERMITTED_HERE = "permitted here"
"""`RtOutcome.detail` of a scheduler left off by the config that would have been granted."""


class RtStatus(enum.Enum):
    APPLIED = "on"
    OFF = "off"
    """Not requested by the config."""
    NOT_PERMITTED = "not permitted"
    UNSUPPORTED = "unsupported"
    FAILED = "failed"


@dataclass(frozen=True)
class RtOutcome:
    status: RtStatus
    detail: str = ""
    """Why it was not applied, how to permit it, or what it did."""

    def text(self, name: str) -> str:
        extra = f" ({self.detail})" if self.detail else ""
        return f"{name} {self.status.value}{extra}"


@dataclass(frozen=True)
class RealtimeReport:
    scheduler: RtOutcome
    memory_lock: RtOutcome
    cpu_pin: RtOutcome

    @property
    def applied(self) -> list[str]:
        """Names of the measures that took effect."""
        return [name for name, out in self._items() if out.status is RtStatus.APPLIED]

    def _items(self) -> list[tuple[str, RtOutcome]]:
        return [
            ("SCHED_FIFO", self.scheduler),
            ("memory lock", self.memory_lock),
            ("CPU pin", self.cpu_pin),
        ]

    def line(self) -> str:
        """One line for the start-up banner: what took effect, what did not and why."""
        items = self._items()
        if all(out.status is RtStatus.OFF for _, out in items):
            if self.scheduler.detail == PERMITTED_HERE:
                return (
                    "off (service.realtime: false, service.cpu: null; SCHED_FIFO is permitted "
                    "here: service.realtime: true keeps the kernel's own work off the loop)"
                )
            return "off (service.realtime: false, service.cpu: null)"
        parts = "; ".join(out.text(name) for name, out in items)
        refused = any(out.status not in (RtStatus.APPLIED, RtStatus.OFF) for _, out in items)
        return parts + ("; running normally otherwise" if refused else "")

    def as_dict(self) -> dict[str, dict[str, str]]:
        return {
            key: {"status": out.status.name, "detail": out.detail}
            for key, out in (
                ("scheduler", self.scheduler),
                ("memory_lock", self.memory_lock),
                ("cpu_pin", self.cpu_pin),
            )
        }


# ----------------------------------------------------------------------------- scheduler
def set_fifo(priority: int) -> RtOutcome:
    """SCHED_FIFO at `priority` for the calling thread (reset on fork/clone)."""
    if not hasattr(os, "sched_setscheduler") or not hasattr(os, "SCHED_FIFO"):
        return RtOutcome(RtStatus.UNSUPPORTED, f"no SCHED_FIFO on {platform.system()}")
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        return RtOutcome(RtStatus.FAILED, f"priority {priority} outside {lo}-{hi}")
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except PermissionError:
        limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
        return RtOutcome(
            RtStatus.NOT_PERMITTED,
            f"needs CAP_SYS_NICE or an rtprio limit >= {priority}, have {limit}: "
            f"limits.conf '@group - rtprio {priority}'",
        )
    except OSError as exc:
        return RtOutcome(RtStatus.FAILED, exc.strerror or str(exc))
    return RtOutcome(RtStatus.APPLIED, f"priority {priority}")


def fifo_permitted(priority: int) -> bool:
    """Whether `set_fifo(priority)` would be granted, asked without trying: CAP_SYS_NICE
    or an rtprio limit of at least `priority` (Linux)."""
    if not hasattr(os, "SCHED_FIFO") or platform.system() != "Linux":
        return False
    limit = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    return _has_cap(CAP_SYS_NICE) or limit == resource.RLIM_INFINITY or limit >= priority


# ----------------------------------------------------------------------------- memory
def _mcl_flags() -> tuple[int, int]:
    """(MCL_CURRENT, MCL_FUTURE) of this Linux architecture (asm/mman.h)."""
    machine = platform.machine().lower()
    if machine.startswith(("ppc", "powerpc", "sparc", "alpha")):
        return 0x2000, 0x4000
    return 1, 2


def _has_cap(bit: int) -> bool:
    """Whether the process's effective capabilities hold capability `bit`."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except (OSError, ValueError):
        pass
    return os.geteuid() == 0


def _locked_kib() -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmLck:"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return None


def lock_memory() -> RtOutcome:
    """mlockall(MCL_CURRENT | MCL_FUTURE) where the lock limit cannot bite later."""
    if platform.system() != "Linux":
        return RtOutcome(
            RtStatus.UNSUPPORTED, f"mlockall used on Linux only, not {platform.system()}"
        )
    soft = resource.getrlimit(resource.RLIMIT_MEMLOCK)[0]
    if soft != resource.RLIM_INFINITY and not _has_cap(CAP_IPC_LOCK):
        return RtOutcome(
            RtStatus.NOT_PERMITTED,
            f"RLIMIT_MEMLOCK is {soft // 1024} KiB: needs CAP_IPC_LOCK or "
            f"limits.conf '@group - memlock unlimited'",
        )
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        libc = ctypes.CDLL(name, use_errno=True)
    except OSError as exc:
        return RtOutcome(RtStatus.UNSUPPORTED, f"cannot load {name}: {exc}")
    current, future = _mcl_flags()
    if libc.mlockall(current | future) != 0:
        err = ctypes.get_errno()
        status = RtStatus.NOT_PERMITTED if err in (1, 12) else RtStatus.FAILED  # EPERM, ENOMEM
        return RtOutcome(status, os.strerror(err))
    kib = _locked_kib()
    return RtOutcome(RtStatus.APPLIED, f"{kib // 1024} MiB locked" if kib is not None else "")


# ----------------------------------------------------------------------------- CPU
def allowed_cpus() -> set[int] | None:
    """CPUs this process may run on; None where the OS does not say."""
    getter = getattr(os, "sched_getaffinity", None)
    return set(getter(0)) if getter else None


def _ranges(cpus: set[int]) -> str:
    out, run = [], []
    for c in sorted(cpus):
        if run and c == run[-1] + 1:
            run.append(c)
        else:
            if run:
                out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
            run = [c]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ",".join(out)


def validate_cpu(cpu: int | None) -> None:
    """Raise `ConfigError` naming `service.cpu` if this process may not run on `cpu`."""
    if cpu is None:
        return
    allowed = allowed_cpus()
    if allowed is not None and cpu not in allowed:
        raise ConfigError(
            f"service.cpu: expected one of the CPUs this process may run on "
            f"({_ranges(allowed)}), got {cpu}"
        )


def pin_cpu(cpu: int | None) -> RtOutcome:
    """Pin the calling thread to `cpu` (None: leave the affinity alone)."""
    if cpu is None:
        return RtOutcome(RtStatus.OFF)
    if not hasattr(os, "sched_setaffinity"):
        return RtOutcome(RtStatus.UNSUPPORTED, f"no sched_setaffinity on {platform.system()}")
    allowed = allowed_cpus() or set()
    if cpu not in allowed:
        return RtOutcome(RtStatus.FAILED, f"CPU {cpu} not in the allowed set {_ranges(allowed)}")
    try:
        os.sched_setaffinity(0, {cpu})
    except PermissionError:
        return RtOutcome(RtStatus.NOT_PERMITTED, f"CPU {cpu}")
    except OSError as exc:
        return RtOutcome(RtStatus.FAILED, exc.strerror or str(exc))
    return RtOutcome(RtStatus.APPLIED, f"CPU {cpu}")


# ----------------------------------------------------------------------------- all
def apply_realtime(realtime: bool, rt_priority: int, cpu: int | None) -> RealtimeReport:
    """Apply what the config asks for, from the loop thread, once at start-up."""
    if realtime:
        scheduler, memory = set_fifo(rt_priority), lock_memory()
    else:
        memory = RtOutcome(RtStatus.OFF)
        scheduler = RtOutcome(RtStatus.OFF, PERMITTED_HERE if fifo_permitted(rt_priority) else "")
    return RealtimeReport(scheduler=scheduler, memory_lock=memory, cpu_pin=pin_cpu(cpu))
