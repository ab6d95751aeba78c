"""Lower a helper process's CPU priority below the control loop's: the perception process
(`vis.stream.nice`) and the demo operator (`cafe.service.demo_process.DEMO_NICE`).

Two measures, neither needing a privilege, applied by the process to itself before any
thread that does work exists (threads inherit both; on Linux both are per thread):

- `nice(n)`: a smaller CPU share when the two compete for a core;
- SCHED_BATCH: the scheduler never lets a waking thread of this process (a renderer or
  encoder whose frame is due) preempt a running one, so it does not interrupt the control
  loop's busy-wait or tick on that core; it runs where a core is free or at the next
  regular scheduling decision instead.

A child of `cafe serve` applies them itself because the service's threads exist when it
starts it (`preexec_fn` is unsafe then) and the control loop must keep its own priority.
"""

from __future__ import annotations

import os


def lower_priority(nice: int) -> list[str]:
    """Apply `nice` [0-19] and SCHED_BATCH to the calling process; returns what took
    effect (e.g. ["nice +10", "SCHED_BATCH"]). Never raises: an OS without one of them
    keeps running at its priority."""
    done = []
    if nice:
        try:
            os.nice(nice)
            done.append(f"nice +{nice}")
        except OSError:
            pass
    batch = getattr(os, "SCHED_BATCH", None)
    if batch is not None and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, batch, os.sched_param(0))
            done.append("SCHED_BATCH")
        except OSError:
            pass
    return done
