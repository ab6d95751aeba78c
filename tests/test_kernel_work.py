"""The kernel's periodic work named at start-up (`cafe/service/kernel_work.py`): the
conntrack table's size read from /proc, and the banner line only where its collector
delays the loop."""

from __future__ import annotations

import pytest

from cafe.service.kernel_work import CONNTRACK_ADVISED, conntrack_buckets, kernel_work_line


@pytest.mark.parametrize(
    "text, expected",
    [
        pytest.param("262144\n", 262144, id="the-vm-default"),
        pytest.param("16384", 16384, id="tuned"),
        pytest.param("", None, id="empty"),
        pytest.param("many\n", None, id="not-a-number"),
        pytest.param(None, None, id="no-conntrack"),
    ],
)
def test_conntrack_buckets(tmp_path, text, expected):
    path = tmp_path / "nf_conntrack_buckets"
    if text is not None:
        path.write_text(text)
    assert conntrack_buckets(path) == expected


@pytest.mark.parametrize(
    "buckets, fifo, named",
    [
        pytest.param(262144, False, True, id="vm-default-without-fifo"),
        pytest.param(CONNTRACK_ADVISED + 1, False, True, id="just-above-the-advised-size"),
        pytest.param(CONNTRACK_ADVISED, False, False, id="the-advised-size"),
        pytest.param(4096, False, False, id="small-table"),
        pytest.param(262144, True, False, id="sched-fifo-keeps-it-off-the-loop"),
        pytest.param(None, False, False, id="no-conntrack"),
    ],
)
def test_the_line_appears_only_where_the_collector_delays_the_loop(buckets, fifo, named):
    line = kernel_work_line(buckets, fifo)
    assert (line is not None) == named
    if named:
        # It names the size, both remedies with their keys, and where to read more.
        assert f"conntrack table {buckets} buckets" in line
        assert "service.realtime: true" in line
        assert f"net.netfilter.nf_conntrack_buckets = {CONNTRACK_ADVISED}" in line
        assert "docs/configuration.md" in line
        assert "\n" not in line


@pytest.mark.parametrize(
    "buckets, scan",
    [
        pytest.param(262144, "~9 ms", id="vm-default"),
        pytest.param(65536, "~2 ms", id="quarter"),
    ],
)
def test_the_line_scales_the_scan_with_the_table(buckets, scan):
    assert f"({scan} at once on the Zen 5 VM)" in kernel_work_line(buckets, False)
