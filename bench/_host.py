"""What the host did to this machine while a benchmark ran: steal time per vCPU.

On a virtual machine the hypervisor may run another guest on one of our vCPUs; Linux counts
that time as *steal* in `/proc/stat`. On this project's 2-core VMs the same code measured
minutes apart differed 2× (and 1.6 % vs 12 % missed ticks) with steal between a few and
32 % of both vCPUs, so every loop or solver number is printed and stored with the steal
of its own measured window:

    before = cpu_times()
    ... measure ...
    share = host_share(before, cpu_times())   # None where /proc/stat is missing
    print(describe(share))

Shares are in per cent of the window's time on each vCPU (jiffies, USER_HZ = 100 per
second: a 1 s window resolves 1 %). `busy` is user + nice + system + irq + softirq (every
process on the machine, this one included), `idle` is idle + iowait.
"""

from __future__ import annotations

import platform
from pathlib import Path

_FIELDS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")
"""The first eight columns of a `cpu` line (guest time is already inside `user`)."""
_BUSY = ("user", "nice", "system", "irq", "softirq")
_IDLE = ("idle", "iowait")


def cpu_times(text: str | None = None) -> dict[str, tuple[int, ...]] | None:
    """Jiffies per `cpu` line of `/proc/stat` (or of `text`): {"cpu": total of all vCPUs,
    "cpu0": ..., ...}, each the eight fields of `_FIELDS`. None where it cannot be read."""
    if text is None:
        try:
            text = Path("/proc/stat").read_text()
        except OSError:
            return None
    out = {}
    for line in text.splitlines():
        parts = line.split()
        if not parts or not parts[0].startswith("cpu"):
            continue
        try:
            values = tuple(int(v) for v in parts[1 : 1 + len(_FIELDS)])
        except ValueError:
            return None
        if len(values) != len(_FIELDS):
            return None
        out[parts[0]] = values
    return out or None


def host_share(before, after) -> dict | None:
    """Per-cent shares of steal, busy and idle time per vCPU between two `cpu_times()`
    snapshots ("all": every vCPU together). None if either is None, the vCPUs differ, or
    a window has no time (or a counter went backwards: the snapshots do not belong together)."""
    if before is None or after is None or before.keys() != after.keys():
        return None
    out = {}
    for cpu in after:
        delta = dict(
            zip(_FIELDS, (a - b for a, b in zip(after[cpu], before[cpu], strict=True)), strict=True)
        )
        total = sum(delta.values())
        if total <= 0 or min(delta.values()) < 0:
            return None
        name = "all" if cpu == "cpu" else cpu
        out[name] = {
            "steal": 100.0 * delta["steal"] / total,
            "busy": 100.0 * sum(delta[k] for k in _BUSY) / total,
            "idle": 100.0 * sum(delta[k] for k in _IDLE) / total,
        }
    return out if "all" in out else None


def describe(share: dict | None) -> str:
    """One line for a benchmark's table, e.g. "host steal 3.0 % of the vCPU time (cpu0
    2.0 %, cpu1 4.0 %); busy 60.0 %"."""
    if share is None:
        return "host steal: unknown (no /proc/stat)"
    each = ", ".join(f"{k} {v['steal']:.1f} %" for k, v in share.items() if k != "all")
    a = share["all"]
    return (
        f"host steal {a['steal']:.1f} % of the vCPU time ({each}); busy {a['busy']:.1f} %, "
        f"idle {a['idle']:.1f} % (every process)"
    )


# AMD families by microarchitecture (AMD's family/model tables): the same "AMD EPYC" model
# name covers hosts that ran this project's loop 2.5x apart (docs/benchmarks.md, "twelfth
# pass"), so every benchmark names the generation too.
def _amd_generation(family: int, model: int) -> str | None:
    if family == 0x17:
        return "Zen 2" if model >= 0x30 else "Zen / Zen+"
    if family == 0x19:
        return "Zen 4" if 0x10 <= model <= 0x1F or 0x60 <= model <= 0xAF else "Zen 3"
    if family == 0x1A:
        return "Zen 5"
    return None


def cpu_name(text: str | None = None) -> str:
    """The CPU as the benchmarks name it, from `/proc/cpuinfo` (or `text`): the model name,
    then family, model and stepping, the AMD generation where known, and "VM" where the
    kernel sees a hypervisor, e.g. "AMD EPYC (family 26 model 2 stepping 1, Zen 5; VM)".
    `platform.processor()` where /proc/cpuinfo has no model name."""
    if text is None:
        try:
            text = Path("/proc/cpuinfo").read_text()
        except OSError:
            text = ""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            break  # the first processor's block is enough
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name") or platform.processor() or platform.machine() or "unknown"
    try:
        family, model = int(fields["cpu family"]), int(fields["model"])
    except (KeyError, ValueError):
        return name
    ident = f"family {family} model {model}"
    if fields.get("stepping", "").isdigit():
        ident += f" stepping {fields['stepping']}"
    gen = _amd_generation(family, model) if fields.get("vendor_id") == "AuthenticAMD" else None
    extra = [gen] if gen else []
    if "hypervisor" in fields.get("flags", "").split():
        extra.append("VM")
    return f"{name} ({ident}" + (f", {'; '.join(extra)}" if extra else "") + ")"
