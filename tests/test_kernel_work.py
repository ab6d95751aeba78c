"""The kernel's periodic work named at start-up (`cafe/service/kernel_work.py`): the
conntrack table's size read from /proc, and the banner line only where its collector
delays the loop."""

from __future__ import annotations

import numpy as np
import pytest

from cafe.service.kernel_work import (
    MIN_ADVISED,
    NS_PER_BUCKET,
    SCAN_SHARE,
    advised_buckets,
    conntrack_buckets,
    kernel_work_line,
)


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
    "rate_hz, advised",
    [
        pytest.param(50.0, 262144, id="50-hz-the-config-minimum"),
        pytest.param(500.0, 16384, id="500-hz-the-shipped-rate"),
        pytest.param(1000.0, 8192, id="1-khz-the-franka-rate"),
        pytest.param(2000.0, 4096, id="2-khz-the-config-maximum"),
    ],
)
def test_the_advised_table_follows_the_control_rate(rate_hz, advised):
    assert advised_buckets(rate_hz) == advised


@pytest.mark.parametrize("seed", range(5))
def test_the_advised_table_is_the_largest_whose_scan_fits_the_share(seed):
    # Seeded rates over the config's range: a power of two, its scan within SCAN_SHARE of
    # the period, and the next power's not (unless the floor holds it up).
    rng = np.random.default_rng(seed)
    for rate_hz in rng.uniform(50.0, 2000.0, 50):
        advised = advised_buckets(rate_hz)
        budget_s = SCAN_SHARE / rate_hz
        assert advised >= MIN_ADVISED and advised & (advised - 1) == 0, rate_hz
        assert advised == MIN_ADVISED or advised * NS_PER_BUCKET * 1e-9 <= budget_s, rate_hz
        assert 2 * advised * NS_PER_BUCKET * 1e-9 > budget_s, rate_hz


@pytest.mark.parametrize(
    "buckets, fifo, rate_hz, named",
    [
        pytest.param(262144, False, 500.0, True, id="vm-default-without-fifo"),
        pytest.param(16385, False, 500.0, True, id="just-above-the-advised-size"),
        pytest.param(16384, False, 500.0, False, id="the-advised-size"),
        pytest.param(16384, False, 1000.0, True, id="the-500-hz-size-at-1-khz"),
        pytest.param(8192, False, 1000.0, False, id="the-1-khz-size"),
        pytest.param(4096, False, 500.0, False, id="small-table"),
        pytest.param(262144, True, 500.0, False, id="sched-fifo-keeps-it-off-the-loop"),
        pytest.param(262144, True, 1000.0, False, id="sched-fifo-at-1-khz"),
        pytest.param(None, False, 500.0, False, id="no-conntrack"),
    ],
)
def test_the_line_appears_only_where_the_collector_delays_the_loop(buckets, fifo, rate_hz, named):
    line = kernel_work_line(buckets, fifo, rate_hz)
    assert (line is not None) == named
    if named:
        # It names the size, both remedies with their keys (the table advised for this
        # rate), the rate, and where to read more.
        assert f"conntrack table {buckets} buckets" in line
        assert "service.realtime: true" in line
        assert f"net.netfilter.nf_conntrack_buckets = {advised_buckets(rate_hz)} " in line
        assert f"(at {rate_hz:g} Hz; docs/configuration.md)" in line
        assert "\n" not in line


@pytest.mark.parametrize(
    "buckets, scan",
    [
        pytest.param(262144, "~9.4 ms", id="vm-default"),
        pytest.param(65536, "~2.4 ms", id="quarter"),
        pytest.param(16384, "~0.6 ms", id="the-500-hz-size"),
    ],
)
def test_the_line_scales_the_scan_with_the_table(buckets, scan):
    assert f"({scan} at once on the Zen 5 VM)" in kernel_work_line(buckets, False, 1000.0)
