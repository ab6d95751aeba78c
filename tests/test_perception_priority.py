"""The perception process runs below the control loop: nice + SCHED_BATCH, threads too."""

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="SCHED_BATCH is Linux-only")

PROBE = """
import os, threading
from cafe.priority import lower_priority
before = os.getpriority(os.PRIO_PROCESS, 0)
done = lower_priority({nice})
seen = {{}}
def probe():
    seen["policy"] = os.sched_getscheduler(0)
    seen["nice"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
t = threading.Thread(target=probe); t.start(); t.join()
policy = os.sched_getscheduler(0)
print("|".join(done).replace(" ", "") or "-", before, policy, seen["policy"], seen["nice"])
"""


@pytest.mark.parametrize("nice", [pytest.param(0, id="no-nice"), pytest.param(7, id="nice-7")])
def test_lower_priority_applies_to_later_threads(nice):
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(nice=nice)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    done = out[0].split("|")
    before, policy, thread_policy, thread_nice = (int(v) for v in out[1:])
    assert policy == os.SCHED_BATCH
    assert thread_policy == os.SCHED_BATCH
    assert thread_nice == min(19, before + nice)
    assert done == ([f"nice+{nice}"] if nice else []) + ["SCHED_BATCH"]
