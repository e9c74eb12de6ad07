"""Smoke tests of the benchmark runners: bench_pipeline's quickest real run (both forms, ~25 s),
bench_axes' (a few seconds) and run_all on its quickest benchmark, their JSON keys and
invariants (counts and structure, never timing bands: the machine's load is not ours), and the
failure paths (every benchmark's bad arguments, a benchmark that fails or writes no JSON)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.benchmarks import (
    bench_axes,
    bench_design,
    bench_driver_loop,
    bench_ethercat,
    bench_monitor,
    bench_mujoco,
    bench_pipeline,
    bench_transport,
    readme_tables,
    run_all,
)
from tests.support.ros_processes import REPO_ROOT, ros_env

FORM_NODES = {"composed": {"jump_pipeline", "monitor"},
              "processes": {"driver_node", "jump_controller", "monitor"}}


def _finite(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _run(argv: list[str], domain: int, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *argv], cwd=REPO_ROOT, env=ros_env(domain),
                          capture_output=True, text=True, timeout=timeout)


def _check_form(form: str, f: dict) -> None:
    assert f["ok"], f
    lat = f["latency_us"]
    # How many commands the probe (normal priority, beside the SCHED_FIFO nodes) receives
    # depends on the machine's load, down to none: then the figures are absent, not made up.
    for kind in ("state_to_command", "command_publish", "command_arrival"):
        n = lat[kind]["n"]
        assert isinstance(n, int) and n >= 0, (form, kind, n)
        for stat in ("median", "p90", "p99", "max"):
            value = lat[kind][stat]
            assert (_finite(value) and value > 0) if n else value is None, (form, kind, stat)
        if n:
            assert lat[kind]["median"] <= lat[kind]["p99"] <= lat[kind]["max"]
    # A command cannot leave its publisher before the state it answers was stamped, nor
    # arrive one hop away before it left.
    if lat["command_publish"]["n"] and lat["command_arrival"]["n"]:
        assert lat["command_publish"]["median"] <= lat["command_arrival"]["median"]
    c = f["commands"]
    # The driver's counters need two of its /diagnostics (1 s apart) inside the window: on a
    # loaded machine a 1 s window may hold fewer, and then they are absent, not made up.
    if "cycles" in c:
        assert _finite(c["cycles"]) and c["cycles"] > 0
        # The 1 kHz loop cannot run more cycles than the time between its diagnostics allows.
        assert c["cycles"] <= 1000 * c["diag_window_s"] * 1.05 + 5
        assert 0 <= c["missed"] <= c["cycles"]
        assert c["missed_fraction"] == pytest.approx(c["missed"] / c["cycles"])
        assert c["on_time"] + c["late_applied"] + c["late_dropped"] <= c["cycles"] + 2
        assert _finite(f["recorder"]["motor_states_recorded_per_driver_cycle"])
        assert _finite(f["loop"]["lateness_p99_us_median"])
    rec = f["recorder"]
    # From the monitor's counters when they bound the window, else from the closed bag.
    assert rec["messages_per_s_source"] in ("monitor_diagnostics", "bag"), rec
    assert _finite(rec["messages_per_s"]) and rec["messages_per_s"] > 0
    assert rec["bag"]["message_count"] > 0 and rec["bag"]["topics"]["/evrr/motor_state"] > 0
    cpu = f["cpu"]
    assert set(cpu["per_node"]) == FORM_NODES[form]
    for node in cpu["per_node"].values():
        assert _finite(node["percent_of_one_core"]) and node["percent_of_one_core"] >= 0
    assert _finite(cpu["machine_busy_percent_of_one_core"])
    assert f["sequence"]["window_s"] >= 1.0


@pytest.mark.slow
def test_bench_pipeline_quick_run_writes_the_documented_json(tmp_path: Path, ros_domain: int):
    out = tmp_path / "bench_pipeline.json"
    done = _run(["tests.benchmarks.bench_pipeline", "--seconds", "1", "--out", str(out),
                 "--domain", str(ros_domain)], ros_domain, timeout=150)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "bench_pipeline"
    assert set(doc["forms"]) == set(bench_pipeline.FORMS)
    for form, f in doc["forms"].items():
        try:
            _check_form(form, f)
        except (AssertionError, KeyError, TypeError) as exc:
            raise AssertionError(f"{form}: {exc!r}\n{json.dumps(f, indent=1)[:6000]}\n"
                                 f"{done.stdout[-2000:]}") from exc
    # Composed: the command is computed inside the cycle that stamped its state.
    probe = doc["forms"]["composed"]["commands"]["probe"]
    # (how many within one period is a latency figure: the benchmark reports it, on any load)
    assert 0.0 <= probe["published_within_one_period_fraction"] <= 1.0
    assert doc["forms"]["composed"]["cpu"]["per_node"]["jump_pipeline"]["sched_fifo_threads"] >= 0
    comp = doc["comparison"]
    # A latency ratio needs that latency in both forms; on a loaded machine the probe may
    # receive no command of one form (see _check_form), and then the ratio is absent.
    forms = doc["forms"]
    for key, kind in (("latency_median", "state_to_command"), ("latency_p99", "state_to_command"),
                      ("command_publish_median", "command_publish"), ("pipeline_cpu", None)):
        measured = kind is None or all(f["latency_us"][kind]["n"] for f in forms.values())
        assert (_finite(comp[key]) and comp[key] > 0) if measured else comp[key] is None, key
    assert doc["recommendation"]["form"] in bench_pipeline.FORMS


def _check_percentiles(block: dict, keys: tuple[str, ...] = ("p50", "p99", "p999", "max")):
    values = [block[k] for k in keys]
    assert all(_finite(v) and v >= 0 for v in values), block
    assert values == sorted(values), block


@pytest.mark.parametrize("cycle", ["default", "direct"])
def test_bench_axes_quick_run_writes_the_documented_json(cycle: str, tmp_path: Path,
                                                         ros_domain: int):
    out = tmp_path / "bench_axes.json"
    axes, seconds, rate = [1, 3], 0.3, 1000
    form = [] if cycle == "default" else ["--cycle", cycle]
    done = _run(["tests.benchmarks.bench_axes", "--axes", ",".join(map(str, axes)),
                 "--seconds", str(seconds), "--chunk-s", "0.1", "--out", str(out),
                 "--domain", str(ros_domain), *form], ros_domain, timeout=120)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    doc = json.loads(out.read_text())
    cycles = round(seconds * rate)
    assert doc["benchmark"] == "bench_axes" and doc["axes"] == axes
    assert doc["rate_hz"] == rate and doc["cycles_per_variant"] == cycles
    # the driver's own N-axis cycle wherever evrr_drivers has it
    driver = bench_axes.driver_cycle_takes_axes() and cycle == "default"
    assert doc["cycle"]["form"] == ("DriverCycle" if driver else "direct")
    # Every variant runs exactly its cycles, however late (an overrun delays, never drops).
    assert doc["bare"]["cycles"] == cycles
    _check_percentiles(doc["bare"]["work_us"])
    assert [v["axes"] for v in doc["variants"]] == axes
    for v in doc["variants"]:
        n = v["axes"]
        # DriverCycle: one motor state naming every axis; direct: one per axis
        assert v["messages_per_cycle"] == (1 if driver else n)
        assert v["cycles"] == cycles and v["messages_published"] == cycles * (1 if driver else n)
        # The enable sequence and the 1 A command are counted in cycles: no load changes them.
        assert v["drive_states_at_end"] == {"OPERATION_ENABLED": n}, v
        for key in ("work_us", "lateness_us"):
            _check_percentiles(v[key])
        assert v["work_us"]["p50"] > 0
        assert isinstance(v["overruns"], int) and 0 <= v["overruns"] <= cycles
        assert isinstance(v["skipped_cycles"], int) and v["skipped_cycles"] >= 0
        a, c = v["per_axis"], v["cycle_us_mean"]
        assert _finite(a["cpu_percent_of_one_core"])
        assert a["exchange_us_mean"] > 0 and a["publish_us_mean"] > 0
        assert c["exchange"] > 0 and c["state_publish"] > 0 and _finite(c["other"])
        assert set(v["vs_bare"]) >= {"lateness_p99_ratio", "overrun_ratio", "work_p99_ratio"}
    sub = doc["subscriber"]
    assert sub["topics"] == (1 if driver else max(axes))
    published = sum(v["messages_published"] for v in doc["variants"])
    assert sub["messages_received"] is None or 0 <= sub["messages_received"] <= published
    # 14 axes not measured: no goal verdict made up
    assert doc["goal"]["axes"] == bench_axes.GOAL_AXES and doc["goal"]["met"] is None
    assert isinstance(run_all.summary_axes(doc), str)


def test_bench_monitor_quick_run_accounts_for_every_motor_state(tmp_path: Path,
                                                              ros_domain: int):
    """A 4 s lockstep source replayed at 1x into the real monitor: the JSON's structure and its
    accounting (what was replayed is what the bag holds plus what is counted lost; every
    recorded motor state has its knee state), never its timing."""
    out = tmp_path / "bench_monitor.json"
    done = _run(["tests.benchmarks.bench_monitor", "--rates", "1", "--quick",
                 "--domain-id", str(ros_domain), "--out", str(out)], ros_domain, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "bench_monitor" and [r["rate"] for r in doc["rates"]] == [1.0]
    [r] = doc["rates"]
    # 4 s of the source at 1 kHz: its motor states, all of them replayed
    assert doc["source"]["topics"]["/evrr/motor_state"] == 4000
    ms = r["motor_states"]
    assert ms["replayed"] == 4000 and ms["recorded_in_bag"] + ms["lost"] == ms["replayed"]
    assert 0 < ms["received_by_probe"] <= ms["replayed"]
    assert ms["knee_states_in_bag"] == ms["recorded_in_bag"]
    cpu = r["cpu_percent_of_one_core"]
    assert _finite(cpu["monitor"]) and _finite(cpu["baseline_bare_subscriber"])
    lag = r["lag_behind_motor_state_us"]["knee_state"]
    assert lag["n"] > 0 and lag["p50"] <= lag["p99"] <= lag["max"]
    assert set(doc["met"]) == set(doc["targets"]) and doc["met"]["motor_states_lost_at_5x"] is None
    assert "monitor" in run_all.summary_monitor(doc)


def test_run_all_quick_collects_a_benchmark_json(tmp_path: Path, ros_domain: int):
    base = min(ros_domain, run_all.DOMAIN_ID_MAX - 3)
    done = _run(["tests.benchmarks.run_all", "--quick", "--only", "bench_design", "--out-dir",
                 str(tmp_path), "--domain-base", str(base)], ros_domain, timeout=120)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads((tmp_path / "run_all.json").read_text())
    assert report["ok"] is True and report["quick"] is True
    [entry] = report["benchmarks"]
    assert entry["name"] == "bench_design" and entry["ok"] and entry["returncode"] == 0
    assert "designs/CPU-s" in entry["summary"]
    assert "bench_design" in done.stdout and "1/1 benchmarks ok" in done.stdout
    design = json.loads(Path(entry["json_path"]).read_text())
    for name in ("batch_float64", "batch_float32"):
        assert _finite(design["throughput"][name]["designs_per_cpu_s"])
    assert _finite(design["full_study"]["wall_s"])
    assert (tmp_path / "logs" / "bench_design.log").is_file()


# --------------------------------------------------------------------------- failure paths
def _bench(name: str = "bench_fake") -> run_all.Benchmark:
    return run_all.Benchmark(name, (), (), None, lambda doc: f"keys {sorted(doc)}")


def test_run_one_reports_a_failing_benchmark(tmp_path: Path):
    outcome = run_all.run_one(_bench(), True, tmp_path, 180,
                              argv=[sys.executable, "-c", "raise SystemExit(3)"])
    assert not outcome.ok and outcome.returncode == 3
    assert "FAILED" in outcome.summary


def test_run_one_rejects_a_benchmark_without_json(tmp_path: Path):
    stale = tmp_path / "bench_fake.json"
    stale.write_text("{}")  # left over from an earlier run: must not count
    outcome = run_all.run_one(_bench(), True, tmp_path, 180, argv=[sys.executable, "-c", "pass"])
    assert not outcome.ok and outcome.returncode == 0
    assert "no JSON" in outcome.summary


def test_run_one_accepts_a_benchmark_that_wrote_json(tmp_path: Path):
    out = tmp_path / "bench_fake.json"
    code = f"import json; open({str(out)!r}, 'w').write(json.dumps({{'a': 1}}))"
    outcome = run_all.run_one(_bench(), True, tmp_path, 180, argv=[sys.executable, "-c", code])
    assert outcome.ok and outcome.summary == "keys ['a']"


def test_run_one_stops_a_benchmark_at_its_timeout(tmp_path: Path):
    outcome = run_all.run_one(_bench(), True, tmp_path, 180, timeout_s=1.0,
                              argv=[sys.executable, "-c", "import time; time.sleep(60)"])
    assert not outcome.ok and "timed out" in outcome.summary and outcome.seconds < 30


def test_run_all_exits_nonzero_when_one_benchmark_fails(tmp_path: Path, monkeypatch):
    def fake_run_one(bench, quick, out_dir, base, timeout=None):
        ok = bench.name != "bench_design"
        return run_all.Outcome(bench.name, ok, 0 if ok else 1, 0.1, "", "", "x")

    monkeypatch.setattr(run_all, "run_one", fake_run_one)
    assert run_all.main(["--only", "bench_design", "--out-dir", str(tmp_path)]) == 1
    assert run_all.main(["--only", "bench_pipeline", "--out-dir", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "run_all.json").read_text())
    assert [b["name"] for b in report["benchmarks"]] == ["bench_pipeline"]


@pytest.mark.parametrize("argv", [["--only", "bench_nothing"], ["--domain-base", "231"],
                                  ["--timeout", "0"]])
def test_run_all_rejects_bad_arguments(argv: list[str], tmp_path: Path):
    with pytest.raises(SystemExit) as exc:
        run_all.main([*argv, "--out-dir", str(tmp_path)])
    assert exc.value.code == 2


# Every benchmark refuses a count, rate or duration out of range before it runs: exit 2 with a
# message naming the option and the allowed range (argparse only, no benchmark starts).
BAD_INPUT = [
    (bench_transport, ["--seconds", "0"]), (bench_transport, ["--seconds", "-1"]),
    (bench_transport, ["--rate", "0"]), (bench_transport, ["--repeats", "0"]),
    (bench_transport, ["--domain", "233"]),
    (bench_design, ["--reference-designs", "0"]), (bench_design, ["--repeat", "0"]),
    (bench_design, ["--repeat", "-2"]),
    (bench_driver_loop, ["--seconds", "0"]), (bench_driver_loop, ["--chunk-s", "-0.5"]),
    (bench_driver_loop, ["--seconds", "nan"]), (bench_driver_loop, ["--sched-priority", "100"]),
    (bench_pipeline, ["--seconds", "0"]), (bench_pipeline, ["--repeats", "0"]),
    (bench_pipeline, ["--attempts", "0"]),
    (bench_mujoco, ["--bursts", "0"]), (bench_mujoco, ["--repeat", "0"]),
    (bench_mujoco, ["--substeps", "0"]), (bench_mujoco, ["--substeps", "5,x"]),
    (bench_axes, ["--axes", "0"]), (bench_axes, ["--axes", "-1"]),
    (bench_axes, ["--axes", "1,0,4"]), (bench_axes, ["--axes", ","]),
    (bench_axes, ["--axes", "4,4"]), (bench_axes, ["--seconds", "0"]),
    (bench_axes, ["--chunk-s", "0"]), (bench_axes, ["--rate", "0"]),
    (bench_axes, ["--rate", "-1000"]), (bench_axes, ["--seconds", "inf"]),
    (bench_monitor, ["--rates", "0"]), (bench_monitor, ["--rates", "1,-5"]),
    (bench_monitor, ["--rates", "1,1"]), (bench_monitor, ["--rates", "nan"]),
    (bench_monitor, ["--source-seconds", "3.9"]), (bench_monitor, ["--domain-id", "233"]),
    (bench_ethercat, ["--backends", "sim,profinet"]), (bench_ethercat, ["--backends", "sim,sim"]),
    (bench_ethercat, ["--axes", "15"]), (bench_ethercat, ["--axes", "0"]),
    (bench_ethercat, ["--seconds", "0"]), (bench_ethercat, ["--rate", "50"]),
    (bench_ethercat, ["--sched-priority", "100"]),
]


@pytest.mark.parametrize(("module", "argv"), BAD_INPUT,
                         ids=[f"{m.__name__.rsplit('.', 1)[1]}:{' '.join(a)}" for m, a in BAD_INPUT])
def test_benchmarks_refuse_bad_input_naming_the_option(module, argv: list[str], capsys):
    with pytest.raises(SystemExit) as exc:
        module.parse_args(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {argv[0]}" in err and "allowed" in err, err


def test_every_benchmark_has_a_bad_input_case():
    covered = {m.__name__.rsplit(".", 1)[1] for m, _ in BAD_INPUT}
    assert covered == {b.name for b in run_all.BENCHMARKS}


def test_summaries_read_the_published_json():
    """run_all's one-liners on the published snapshot: every key they read is there."""
    for bench in run_all.BENCHMARKS:
        doc = json.loads((readme_tables.PUBLISHED_DIR / f"{bench.name}.json").read_text())
        line = bench.summary(doc)
        assert line and "n/a" not in line.split(";")[0], (bench.name, line)


@pytest.mark.parametrize("argv", [["--forms", "composed,bogus"], ["--seconds", "0"],
                                  ["--domain", "233"], ["--set", "driver_node.watchdog_ms=1"],
                                  ["--set", "nobody:x=1"], ["--rt-threads", "100"]])
def test_bench_pipeline_rejects_bad_arguments(argv: list[str]):
    with pytest.raises(SystemExit) as exc:
        bench_pipeline.parse_args(argv)
    assert exc.value.code == 2


def test_bench_pipeline_parses_overrides():
    args = bench_pipeline.parse_args(["--set", "driver_node:watchdog_ms=20",
                                      "--set", "jump_controller:stale_state_ms=50",
                                      "--forms", "processes"])
    assert args.extra == {"driver_node": {"watchdog_ms": "20"},
                          "jump_controller": {"stale_state_ms": "50"}}
    assert args.form_list == ["processes"]
    assert bench_pipeline.profile(args)[0] == "overrides"


# --------------------------------------------------------------------------- summary pieces
@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 20_000), st.sampled_from(["idle", "ready", "fault"])),
                max_size=12),
       st.integers(1, 10_000), st.integers(1, 10_000))
def test_phase_times_cover_the_window_exactly(transitions, start, length):
    run = bench_pipeline.RunData("composed")
    run.window_wall_ns = (start * 1000, (start + length) * 1000)
    run.transitions = [(t * 1000, p) for t, p in transitions]
    times = bench_pipeline.phase_times_s(run)
    assert all(v > 0 for v in times.values())
    assert sum(times.values()) == pytest.approx(length * 1e-6)


def _form(missed: float, p99: float) -> dict:
    return {"latency_us": {"state_to_command": {"median": p99 / 2, "p99": p99},
                           "command_publish": {"median": p99 / 3, "p99": p99 / 2}},
            "commands": {"missed_fraction": missed}, "sequence": {"faults_per_minute": 0.0},
            "cpu": {"pipeline_percent_of_one_core": 50.0},
            "recorder": {"messages_per_s": 5000.0}, "loop": {"lateness_p99_us_median": 10.0}}


@pytest.mark.parametrize(("composed", "processes", "best"), [
    (_form(0.0, 500.0), _form(0.3, 100_000.0), "composed"),
    (_form(0.2, 500.0), _form(0.0, 900.0), "processes"),  # fewer missed commands wins
    (_form(0.0, 900.0), _form(0.0, 500.0), "processes"),  # then the lower p99
])
def test_recommendation_follows_the_numbers(composed, processes, best):
    ratios, rec = bench_pipeline.compare({"composed": composed, "processes": processes})
    assert rec["form"] == best
    assert ratios["latency_p99"] == pytest.approx(processes["latency_us"]["state_to_command"]["p99"]
                                                  / composed["latency_us"]["state_to_command"]["p99"])


def test_percentiles_of_nothing_are_null_not_nan():
    p = bench_pipeline.percentiles_us([])
    assert p["n"] == 0 and p["median"] is None
    q = bench_pipeline.percentiles_us([1000, 2000, 3000])
    assert q["median"] == pytest.approx(2.0) and q["max"] == pytest.approx(3.0)


def test_bench_ethercat_quick_run_writes_the_documented_json(tmp_path: Path, ros_domain: int):
    """sim and ethercat (emulated slaves, real frames: root), one axis, 0.2 s: the JSON's
    structure and counts, never its timing."""
    import os

    out = tmp_path / "bench_ethercat.json"
    done = _run(["tests.benchmarks.bench_ethercat", "--backends", "sim,ethercat", "--axes", "1",
                 "--seconds", "0.2", "--warmup-cycles", "50", "--out", str(out)], ros_domain,
                timeout=120)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "bench_ethercat" and doc["settings"]["axes"] == [1]
    by = {r["backend"]: r for r in doc["results"]}
    assert set(by) == {"sim", "ethercat"}
    ran = [by["sim"]] + ([by["ethercat"]] if os.geteuid() == 0 else [])
    for r in ran:
        assert r["ok"] and r["cycles"] == 200 and r["exchange_us"]["n"] == 200, r
        ex = r["exchange_us"]
        assert 0 < ex["p50"] <= ex["p99"] <= ex["p999"] <= ex["max"], ex
        assert _finite(r["lateness_us"]["p99"]), r
    if os.geteuid() == 0:
        assert by["ethercat"]["bus"]["cycles"] == 250, by["ethercat"]["bus"]  # warm-up too
    else:
        assert not by["ethercat"]["ok"] and "root" in by["ethercat"]["error"]
    assert "sim x1" in run_all.summary_ethercat(doc)
