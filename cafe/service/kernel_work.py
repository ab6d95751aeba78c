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
larger than `advised_buckets(control.rate_hz)` and the loop runs without SCHED_FIFO. The
advice follows the rate, as the tick's slack does: 16 384 buckets at 500 Hz, 8 192 at 1 kHz.
At 1 kHz on the Zen 5 VM a 16 384-bucket scan took 0.48-0.57 ms of the 1 ms period, beside
a tick of 0.27-0.37 ms, and a late tick overlapped each of the 5 scans on the loop's CPU;
at 8 192 a scan took 0.24-0.30 ms and 2 of 5 did (docs/benchmarks.md, "eighteenth pass").
Nothing is changed here: the sysctl is the machine's, not the service's.
"""

from __future__ import annotations

from pathlib import Path

CONNTRACK_BUCKETS = Path("/proc/sys/net/netfilter/nf_conntrack_buckets")

NS_PER_BUCKET = 36.0
"""Scan cost [ns per bucket] traced on the 2-core Zen 5 VM (9.5 ms / 262 144, 0.56 ms /
16 384, 0.28 ms / 8 192): only the order of magnitude carries over to another CPU."""

SCAN_SHARE = 0.5
"""Share of the control period [-] the collector's scan may take at once: a tick delayed
by it still has the other half to run in (the issue's target at 500 Hz: whole tick p99
0.6 ms of 2 ms; at 1 kHz on the Zen 5 VM the whole tick took 0.27-0.37 ms p50 of 1 ms)."""

MIN_ADVISED = 1024
"""The smallest table [buckets] ever advised (~0.04 ms to scan): below it the scan is
noise beside a tick, whatever the rate (`control.rate_hz` allows up to 2 kHz: 4 096)."""


def advised_buckets(rate_hz: float) -> int:
    """The largest power-of-two table [buckets] whose scan (`NS_PER_BUCKET` each) takes at
    most `SCAN_SHARE` of the control period at `rate_hz` [Hz]: 16 384 at 500 Hz, 8 192 at
    1 kHz; never below `MIN_ADVISED`."""
    most = SCAN_SHARE / rate_hz / (NS_PER_BUCKET * 1e-9)
    advised = MIN_ADVISED
    while advised * 2 <= most:
        advised *= 2
    return advised


def conntrack_buckets(path: Path = CONNTRACK_BUCKETS) -> int | None:
    """Size of netfilter's connection-tracking hash table [buckets]; None without conntrack
    (no file: the module is not loaded) or where it cannot be read."""
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def kernel_work_line(buckets: int | None, fifo_applied: bool, rate_hz: float) -> str | None:
    """One banner line naming the conntrack collector and the two remedies, or None where it
    does not delay the loop (no conntrack, a table of at most `advised_buckets(rate_hz)`,
    or a loop thread at SCHED_FIFO). `rate_hz`: `control.rate_hz` [Hz]."""
    advised = advised_buckets(rate_hz)
    if buckets is None or buckets <= advised or fifo_applied:
        return None
    scan_ms = buckets * NS_PER_BUCKET * 1e-6
    return (
        f"conntrack table {buckets} buckets: the kernel scans it every ~61 s on one CPU "
        f"(~{scan_ms:.1f} ms at once on the Zen 5 VM), delaying a loop without SCHED_FIFO; "
        f"service.realtime: true or net.netfilter.nf_conntrack_buckets = {advised} "
        f"(at {rate_hz:g} Hz; docs/configuration.md)"
    )
