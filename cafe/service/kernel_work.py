"""The kernel's own periodic work that delays a control loop without SCHED_FIFO, named at
start-up where it can be measured from /proc without privilege.

One such work is known and settable: netfilter's connection tracking. Its garbage collector
(`gc_worker`, a kernel worker at normal priority) scans every bucket of the conntrack hash
table about once a minute, on one CPU, whether or not any connection is tracked. Traced on
the 2-core Zen 5 VM (docs/benchmarks.md, "fourteenth pass"): 9.2-11.8 ms at once every
61.44 s at the VM's 262 144 buckets, 0.56 ms at 16 384 (~36 ns per bucket); a loop thread
at normal priority on that CPU loses 3-4 ms twice, 2 missed ticks each minute, 12 of the 16
that a calm 10-minute `cafe serve --demo` missed. SCHED_FIFO (`service.realtime: true`)
keeps it off the loop; so does a table sized to what the machine tracks
(`net.netfilter.nf_conntrack_buckets`, docs/configuration.md).

`kernel_work_line` says so in one line of the banner, only where it applies: the table is
larger than `CONNTRACK_ADVISED` and the loop runs without SCHED_FIFO. Nothing is changed
here: the sysctl is the machine's, not the service's.
"""

from __future__ import annotations

from pathlib import Path

CONNTRACK_BUCKETS = Path("/proc/sys/net/netfilter/nf_conntrack_buckets")

CONNTRACK_ADVISED = 16384
"""Buckets [-] at which the collector's scan (0.56 ms at once on the Zen 5 VM) fits in a
500 Hz tick's slack; docs/configuration.md gives it as the robot PC's sysctl."""

NS_PER_BUCKET = 36.0
"""Scan cost [ns per bucket] traced on the 2-core Zen 5 VM (9.5 ms / 262 144, 0.56 ms /
16 384): only the order of magnitude carries over to another CPU."""


def conntrack_buckets(path: Path = CONNTRACK_BUCKETS) -> int | None:
    """Size of netfilter's connection-tracking hash table [buckets]; None without conntrack
    (no file: the module is not loaded) or where it cannot be read."""
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def kernel_work_line(buckets: int | None, fifo_applied: bool) -> str | None:
    """One banner line naming the conntrack collector and the two remedies, or None where it
    does not delay the loop (no conntrack, a table of at most `CONNTRACK_ADVISED` buckets,
    or a loop thread at SCHED_FIFO)."""
    if buckets is None or buckets <= CONNTRACK_ADVISED or fifo_applied:
        return None
    scan_ms = buckets * NS_PER_BUCKET * 1e-6
    return (
        f"conntrack table {buckets} buckets: the kernel scans it every ~61 s on one CPU "
        f"(~{scan_ms:.0f} ms at once on the Zen 5 VM), delaying a loop without SCHED_FIFO; "
        f"service.realtime: true or net.netfilter.nf_conntrack_buckets = {CONNTRACK_ADVISED} "
        "(docs/configuration.md)"
    )
