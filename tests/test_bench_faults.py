"""bench/faults.py: how a phase is cut out of the run and summarised (fixed records).

The benchmark itself (a real `cafe serve` under 20 000 datagrams/s) never runs here; what
is tested is that a phase counts only the state messages of its own span, that the
operator's datagrams accepted are compared with the datagrams sent over that same span,
and that the flood process reports the span it flooded.
"""

import math
import socket
import time

import pytest

from tests.bench_helpers import load_bench

faults = load_bench("faults", "bench_faults")

PERIOD = 0.002


def state(t, ticks, missed, pose_ok, ignored=0, mode="natural", age=8.0, p=(0.0, 0.0, 0.0)):
    """The parts of a `state` message the phase summary and the step ratios read."""
    arm = {
        "mode": mode,
        "input_age_ms": age,
        "target_world": {"p": list(p), "q": [1.0, 0.0, 0.0, 0.0]},
    }
    return {
        "t": t,
        "loop": {"ticks": ticks, "missed_ticks": missed},
        "counters": {"pose_ok": pose_ok, "pose_ignored": ignored},
        "arms": {"left": arm, "right": dict(arm)},
    }


def steady_records(seconds=3.0, rate=30.0, pose_hz=60.0, missed_every=0):
    """Records (receive time, operator datagrams sent, state) of a service that accepts
    every pose datagram the operator sends, 1 ms after it is sent."""
    out = []
    n = int(seconds * rate) + 1
    missed = 0
    for k in range(n):
        t = k / rate
        if missed_every and k and k % missed_every == 0:
            missed += 1
        sent = int(round(t * pose_hz))
        out.append((t + 0.001, sent, state(t, round(t / PERIOD) - missed, missed, sent)))
    return out


def test_window_keeps_only_the_records_received_in_it():
    records = steady_records(seconds=3.0)
    got = faults.in_window(records, 1.0, 2.0)
    assert got, "the window is inside the run"
    assert all(1.0 <= r[0] <= 2.0 for r in got)
    assert len(got) == sum(1.0 <= r[0] <= 2.0 for r in records)


def test_nothing_lost_is_100_percent_accepted():
    got = faults.phase_summary("baseline", steady_records(seconds=3.0), PERIOD)
    assert got["operator_accepted_percent"] == pytest.approx(100.0, abs=1e-9)
    assert got["missed_ticks"] == 0 and got["missed_percent"] == 0.0
    assert got["ticks_due"] == round(3.0 / PERIOD)
    assert got["hold_seen"] is False


def test_a_lost_datagram_shows():
    records = steady_records(seconds=3.0)
    t, sent, last = records[-1]
    lost = dict(last, counters={"pose_ok": last["counters"]["pose_ok"] - 18})
    got = faults.phase_summary("flood", records[:-1] + [(t, sent, lost)], PERIOD)
    assert got["operator_accepted_percent"] == pytest.approx(100.0 * (180 - 18) / 180)


@pytest.mark.parametrize("every", [10, 3])
def test_missed_ticks_are_the_counter_difference_over_the_span(every):
    records = steady_records(seconds=3.0, missed_every=every)
    got = faults.phase_summary("flood", records, PERIOD)
    first, last = records[0][2], records[-1][2]
    missed = last["loop"]["missed_ticks"] - first["loop"]["missed_ticks"]
    assert missed > 0
    assert got["missed_ticks"] == missed
    assert got["missed_percent"] == pytest.approx(100.0 * missed / round(3.0 / PERIOD))


def test_too_few_messages_is_no_summary():
    one = steady_records(seconds=0.0)
    assert faults.phase_summary("flood", one, PERIOD) == {"phase": "flood", "messages": 1}
    assert faults.phase_summary("flood", [], PERIOD) == {"phase": "flood", "messages": 0}


def test_step_ratio_reads_records():
    """A target that moves at exactly the speed limit over 15 ticks gives ratio 1."""
    v_lin = 0.5
    step = v_lin * PERIOD * 15
    records = [
        (k * 0.03, k, state(k * 0.03, 15 * k, 0, k, p=(k * step, 0.0, 0.0))) for k in range(5)
    ]
    lin, ang = faults.step_ratios(records, PERIOD, v_lin, 1.0)
    assert lin == pytest.approx(1.0)
    assert ang == 0.0


def test_service_account_or_the_reason_there_is_none():
    text = (
        "  realtime        off (service.realtime: false)\n"
        "[cafe] t=  30.7s rate= 500.0Hz late_p99=   85us compute_p99=  451us missed=418 "
        "fallbacks=8 pose ok/bad=1751/0\n"
        "cafe: 355 ticks more than 100 us late, 418 missed — preempted 146 (115 missed)\n"
        "cafe: stopped (arms held)\n"
    )
    got = faults._serve_account(text)
    assert got["realtime"] == "off (service.realtime: false)"
    assert got["late_line"].endswith("preempted 146 (115 missed)")
    assert got["missed_ticks"] == 418
    assert "error" in faults._serve_account("Traceback (most recent call last):\n")


@pytest.mark.parametrize("kind", ["flood_garbage", "flood_avatars"])
def test_flood_process_reports_the_span_it_flooded(kind):
    """`flood_main` run here for 0.05 s against a local socket: the span it reports
    starts after it was called, lasts at least the duration asked for, and datagrams
    arrived."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        src = faults.free_udp_port()
        span = [math.nan, math.nan]
        t_call = time.perf_counter()
        faults.flood_main(kind, rx.getsockname()[1], src, 0.0, 0.05, span)
        assert t_call <= span[0] < span[1] <= time.perf_counter()
        assert span[1] - span[0] >= 0.05
        rx.settimeout(5.0)
        assert rx.recv(65536)
