"""bench/targets.py: how issue 12's runs are judged (fixed results, named cases).

The runs themselves are benchmarks (minutes each, machine-dependent) and never run here;
what is tested is that a given result gets the right verdict and that `cafe serve`'s
output is read correctly, including a crashed or interrupted run.
"""

import pytest

from tests.bench_helpers import load_bench

targets = load_bench("targets", "bench_targets")


def loop_result(compute=380.0, tick=590.0, late=40.0, pose_ms=2.4, missed=0.0005, steal=3.0):
    """The keys of a `bench/loop.py --json` result that the judge reads (values in µs)."""
    return {
        "compute_both_arms_us": {"p50": 300.0, "p99": compute},
        "tick_us": {"p50": 450.0, "p99": tick},
        "lateness_us": {"p50": 0.3, "p99": late},
        "pose_to_command_us": {"p50": 1600.0, "p99": pose_ms * 1e3},
        "missed_fraction": missed,
        "host": {"all": {"steal": steal, "busy": 50.0, "idle": 47.0}},
    }


def verdicts(rows):
    return {r.target: r.verdict() for r in rows}


def test_loop_run_within_every_limit():
    rows = targets.judge_loop("loop", loop_result(), full_length=True)
    assert verdicts(rows) == {
        "control compute, both arms, p99": "met",
        "whole tick p99": "met",
        "tick lateness p99": "met",
        "pose -> command p99": "met",
        "missed ticks": "reported",
    }
    assert all(r.steal == 3.0 for r in rows)
    assert rows[3].measured == pytest.approx(2.4) and rows[3].unit == "ms"


@pytest.mark.parametrize(
    ("field", "value", "target"),
    [
        ("compute", 401.0, "control compute, both arms, p99"),
        ("tick", 600.5, "whole tick p99"),
        ("late", 1336.6, "tick lateness p99"),
        ("pose_ms", 2.62, "pose -> command p99"),
    ],
    ids=["compute_over", "tick_over", "lateness_over", "pose_to_command_over"],
)
def test_loop_run_over_one_limit(field, value, target):
    got = verdicts(targets.judge_loop("loop", loop_result(**{field: value}), full_length=True))
    assert got[target] == "NOT met"
    assert [t for t, v in got.items() if v == "NOT met"] == [target]


def test_a_limit_itself_is_met():
    rows = targets.judge_loop("loop", loop_result(compute=400.0, late=50.0), full_length=True)
    assert rows[0].met is True and rows[2].met is True


def test_short_run_is_no_verdict():
    rows = targets.judge_loop("loop", loop_result(compute=900.0), full_length=False)
    assert rows[0].verdict() == "(NOT met: short run)"
    assert rows[1].verdict() == "(met: short run)"


@pytest.mark.parametrize(
    ("name", "missed", "expected"),
    [
        ("load_rt", 0.0009, {"missed ticks, --load 1, realtime": "met"}),
        ("load_rt", 0.0264, {"missed ticks, --load 1, realtime": "NOT met"}),
        ("load", 0.0187, {"missed ticks, --load 1, realtime off": "reported"}),
        ("khz", 0.259, {"missed ticks at 1 kHz": "NOT met", "tick lateness p99 at 1 kHz": "met"}),
    ],
    ids=["realtime_under_0.1pct", "realtime_over", "realtime_off_reported", "1khz"],
)
def test_other_loop_runs(name, missed, expected):
    rows = targets.judge_loop(name, loop_result(missed=missed), full_length=True)
    assert verdicts(rows) == expected


def test_a_failed_run_has_no_values():
    rows = targets.judge_loop("loop", {"error": "bench/loop.py failed"}, full_length=True)
    assert {r.verdict() for r in rows} == {"no value", "reported"}
    assert all(r.measured is None and r.steal is None for r in rows)
    (demo,) = targets.judge_demo({"error": "no status line"}, None, full_length=True)
    assert demo.verdict() == "no value"


def test_unknown_run_is_refused():
    with pytest.raises(ValueError, match="expected one of"):
        targets.judge_loop("demo", loop_result(), full_length=True)


SERVE_OUTPUT = """\
cafe serve: demo operator on 127.0.0.1
  realtime        SCHED_FIFO on (priority 40); memory lock on (827 MiB locked); CPU pin off
[cafe] t=   2.0s rate= 499.0Hz late_p99=  898us compute_p99=  832us missed=3 fallbacks=1 \
pose ok/bad=120/0 ctrl ok/bad=100/0 L=idle(0mm) R=idle(0mm)
[cafe] t= 600.6s rate= 499.5Hz late_p99=  898us compute_p99=  832us missed=9759 fallbacks=1717 \
pose ok/bad=35941/0 ctrl ok/bad=29951/0 L=hold(0mm) R=hold(0mm)
cafe: 43455 ticks more than 100 us late, 9759 missed — overrun 13195 (5258 missed); stolen 25865
cafe: physics: 186998 ticks on the native worker
cafe: stopped (arms held)
"""


def test_serve_output_last_status_and_late_line():
    got = targets.parse_serve(SERVE_OUTPUT)
    assert got == {
        "t_s": 600.6,
        "rate_hz": 499.5,
        "missed_ticks": 9759,
        "qp_fallbacks": 1717,
        "late_ticks": 43455,
        "late_missed": 9759,
        "stopped_cleanly": True,
        "realtime": "SCHED_FIFO on (priority 40); memory lock on (827 MiB locked); CPU pin off",
        "late_line": "cafe: 43455 ticks more than 100 us late, 9759 missed — overrun 13195 "
        "(5258 missed); stolen 25865",
    }
    (row,) = targets.judge_demo(got, 11.1, full_length=True)
    assert (row.measured, row.limit, row.verdict()) == (9759.0, 0, "NOT met")


def test_serve_output_without_late_ticks():
    text = (
        "[cafe] t= 600.1s rate= 500.0Hz late_p99=   20us compute_p99=  300us missed=0 "
        "fallbacks=0 pose ok/bad=1/0 ctrl ok/bad=1/0 L=natural(1mm) R=natural(2mm)\n"
        "cafe: 0 ticks more than 100 us late\ncafe: stopped (arms held)\n"
    )
    got = targets.parse_serve(text)
    assert (got["missed_ticks"], got["late_ticks"], got["late_missed"]) == (0, 0, 0)
    assert got["realtime"] is None  # no banner line: said so, not guessed
    (row,) = targets.judge_demo(got, 0.5, full_length=True)
    assert row.verdict() == "met"


@pytest.mark.parametrize(
    ("text", "missing"),
    [
        ("Traceback (most recent call last):\n  ...\nConfigError: bad key\n", "status line"),
        (SERVE_OUTPUT.split("cafe: 43455")[0], "ticks more than"),
    ],
    ids=["crashed_at_start", "interrupted_before_exit_lines"],
)
def test_serve_output_incomplete(text, missing):
    with pytest.raises(ValueError, match=missing):
        targets.parse_serve(text)


def test_loop_arguments_per_run():
    assert targets.loop_args("loop", 60) == ["--duration", "60"]
    assert targets.loop_args("load_rt", 60) == ["--duration", "60", "--load", "1", "--realtime"]
    assert targets.loop_args("khz", 20.5) == ["--duration", "20.5", "--rate-hz", "1000"]


# ---------------------------------------------------------------- host speed probes
def solver_doc(p50=131.0, cpu_p50=129.5, steal=0.2):
    """The keys of a `bench/solver.py --json` document that a probe reads (µs, %)."""
    return {
        "both_arms": {
            "compute_us": {"p50": p50, "p99": 2 * p50},
            "compute_cpu_us": {"p50": cpu_p50, "p99": 2 * cpu_p50},
        },
        "host": {"all": {"steal": steal, "busy": 50.0, "idle": 49.0}},
    }


def test_probe_reads_the_solver_document():
    assert targets.probe_result(solver_doc()) == {
        "both_arms_p50_us": 131.0,
        "both_arms_cpu_p50_us": 129.5,
        "steal": 0.2,
    }


def test_probe_of_an_incomplete_document_has_no_value():
    assert targets.probe_result({}) == {
        "both_arms_p50_us": None,
        "both_arms_cpu_p50_us": None,
        "steal": None,
    }


def test_probe_runs_the_real_solver_benchmark():
    """The probe's command and the solver benchmark's JSON keys agree (a tiny real run)."""
    result = targets.run_probe(ticks=20, warmup=10)
    assert "error" not in result, result
    assert result["both_arms_p50_us"] > 0 and result["both_arms_cpu_p50_us"] > 0


def probed_row(run, before, after):
    return targets.Row(run, "missed ticks", 0.0, 0.1, "%", 0.1, True, before, after)


@pytest.mark.parametrize(
    ("before", "after", "text"),
    [(131.0, 296.4, "131→296"), (None, 101.2, "-→101"), (None, None, "-→-")],
    ids=["both", "no-probe-before", "no-probes"],
)
def test_probe_column(before, after, text):
    row = probed_row("khz", before, after)
    assert row.probe_text() == text
    assert text in targets.table([row])


@pytest.mark.parametrize(
    ("before", "after", "named"),
    [
        (131.0, 140.0, False),
        (131.0, 196.0, False),  # 1.496x: within the factor
        (131.0, 197.0, True),
        (296.0, 131.0, True),  # faster during the run counts too
        (None, 296.0, False),  # a probe missing: nothing to compare
    ],
    ids=["steady", "just-within", "slower", "faster", "probe-missing"],
)
def test_speed_change_during_a_run(before, after, named):
    assert targets.speed_changes([probed_row("load", before, after)]) == (
        [f"load ({probed_row('load', before, after).probe_text()} us)"] if named else []
    )


def test_a_run_with_several_targets_is_named_once():
    rows = [probed_row("loop", 101.0, 300.0), probed_row("loop", 101.0, 300.0)]
    rows.append(probed_row("khz", 300.0, 290.0))
    assert targets.speed_changes(rows) == ["loop (101→300 us)"]


# ---------------------------------------------------------------- the demo with SCHED_FIFO
def test_the_realtime_demo_is_reported_not_judged():
    (row,) = targets.judge_demo({"missed_ticks": 3}, 0.1, full_length=True, name="demo_rt")
    assert (row.run, row.limit, row.verdict()) == ("demo_rt", None, "reported")
    assert row.target == "missed ticks, cafe serve --demo, realtime"


def test_realtime_config_is_the_shipped_one_with_realtime_on(tmp_path):
    from cafe.config import load_config

    shipped = load_config().model_dump()
    changed = load_config(targets.realtime_config(tmp_path)).model_dump()
    assert (shipped["service"]["realtime"], changed["service"]["realtime"]) == (False, True)
    changed["service"]["realtime"] = False
    assert changed == shipped


def test_realtime_demo_is_asked_for_by_name_only():
    assert "demo_rt" not in targets.RUNS and "demo_rt" in targets.EXTRA_RUNS
