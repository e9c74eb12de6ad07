"""The `optimize` and `mechanism_explorer` executables: outputs written, bad input rejected with
the field named and exit code 2 before any simulation runs."""

from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from evrr_control.design import explorer_cli, optimize_cli

STUDY = Path(__file__).resolve().parents[1] / "config" / "design_study_fullscale.yaml"
RAW = yaml.safe_load(STUDY.read_text())
COARSE = ["--resolution", "r_mm=10,S0_mm=50", "--resolution", "delta_theta_deg=3,k=5"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def write_study(tmp_path: Path, **changes) -> Path:
    data = copy.deepcopy(RAW)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key].update(value)
        else:
            data[key] = value
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_optimize_writes_table_json_and_plots(tmp_path, capsys):
    out = tmp_path / "out"
    code = optimize_cli.main(["--study", str(STUDY), "--out-dir", str(out), "--no-progress",
                              *COARSE])
    assert code == 0
    text = capsys.readouterr().out
    assert "EVRR-K" in text and "FRR-K" in text and "nan" not in text.lower()
    doc = json.loads((out / "design_fullscale.json").read_text())
    assert len(doc["results"]) == 3
    assert doc["study"]["r_m"]["step_mm"] == pytest.approx(10.0)  # the override was applied
    for r in doc["results"]:
        assert r["evrr"]["height_m"] > 0.0 and r["frr"]["height_m"] > 0.0
    pngs = sorted(out.glob("*.png"))
    assert [p.name for p in pngs] == ["best_designs_110deg.png", "best_designs_130deg.png",
                                      "best_designs_150deg.png", "heights.png"]
    for p in pngs:
        data = p.read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 10_000


BAD_FILES = [
    ({"evrr": {"S0_mm": {"min": 250, "max": 100, "step": 5}}}, "evrr.S0_mm.max"),
    ({"leg": {"m2": 0.0}}, "leg.m2"),
    ({"screw_lead_mm": -10}, "screw_lead_mm"),
    ({"initial_angles_rad": [-2.6, 1.0]}, "initial_angles_rad[1]"),
    ({"motor": {"envelope_speeds": [0, 100, 200], "envelope_torques": [5, 6, 1]}},
     "motor.envelope_torques[1]"),
    ({"frr": {"k": {"min": 5, "max": 60, "step": 1}, "k_max": 3}}, "frr.k_max"),
    ({"evrr": {"r_mm": {"min": 25, "max": 75, "step": 1, "unit": "mm"}}}, "evrr.r_mm.unit"),
]


@pytest.mark.parametrize(("changes", "field"), BAD_FILES)
def test_optimize_rejects_bad_study_files_before_simulating(tmp_path, capsys, changes, field):
    out = tmp_path / "out"
    code = optimize_cli.main(["--study", str(write_study(tmp_path, **changes)), "--out-dir",
                              str(out), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert field in err and "allowed" in err
    assert not out.exists()  # nothing ran, nothing written


@pytest.mark.parametrize(("argv", "needle"), [
    (["--resolution", "r_mm=0"], "r_mm"),
    (["--resolution", "r_mm=-1"], "r_mm"),
    (["--resolution", "lead=2"], "--resolution"),
    (["--resolution", "k=two"], "k"),
    (["--study", "/nonexistent/study.yaml"], "/nonexistent/study.yaml"),
    (["--bogus-option"], "--bogus-option"),
])
def test_optimize_rejects_bad_options(tmp_path, capsys, argv, needle):
    code = optimize_cli.main(["--out-dir", str(tmp_path / "out"), "--no-progress", *argv])
    assert code == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_installed_executable_exits_2_on_bad_input(tmp_path):
    exe = Path(sys.executable).parent / "optimize"
    if not exe.exists():
        pytest.skip("console script not installed in this environment")
    bad = write_study(tmp_path, leg={"l2": -0.45})
    proc = subprocess.run([str(exe), "--study", str(bad), "--out-dir", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "leg.l2" in proc.stderr
    assert subprocess.run([str(exe), "--help"], capture_output=True,
                          timeout=120).returncode == 0


def test_mechanism_explorer_writes_table_json_and_png(tmp_path, capsys):
    out = tmp_path / "exp"
    code = explorer_cli.main(["--r-mm", "47", "--s0-mm", "150", "--lead-mm", "10",
                              "--sweep-r-mm", "25,50,75", "--sweep-s0-mm", "100,250",
                              "--out-dir", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "r sweep" in text and "S0 sweep" in text
    doc = json.loads((out / "mechanism_explorer.json").read_text())
    groups = list(doc["groups"].values())
    assert [len(g) for g in groups] == [1, 3, 2]
    # k_max = 2 pi r / Q, independent of S0 (evrr_model.md §3)
    for g in groups[1]:
        assert g["k_max"] == pytest.approx(2 * math.pi * g["r_mm"] / 10.0)
    assert groups[2][0]["k_max"] == pytest.approx(groups[2][1]["k_max"])
    # S0 moves the peak: cos(theta*) = r / (S0 + r), q2* = theta* - pi
    for g in groups[2]:
        theta = math.acos(47.0 / (g["S0_mm"] + 47.0))
        assert g["peak_flexion_deg"] == pytest.approx(180.0 - math.degrees(theta))
    png = (out / "mechanism_explorer.png").read_bytes()
    assert png[:8] == PNG_MAGIC and len(png) > 10_000


@pytest.mark.parametrize(("argv", "needle"), [
    (["--r-mm", "0"], "--r-mm"),
    (["--s0-mm", "-150"], "--s0-mm"),
    (["--lead-mm", "nan"], "--lead-mm"),
    (["--dtheta-deg", "120"], "--dtheta-deg"),
    (["--sweep-r-mm", "25,x"], "--sweep-r-mm"),
    (["--sweep-s0-mm", "100,-5"], "--sweep-s0-mm"),
    (["--step-deg", "0"], "--step-deg"),
])
def test_mechanism_explorer_rejects_bad_input(tmp_path, capsys, argv, needle):
    code = explorer_cli.main([*argv, "--out-dir", str(tmp_path / "exp")])
    assert code == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "exp").exists()


def test_mechanism_explorer_defaults_are_the_platforms_mechanism(tmp_path, capsys):
    """Without options the base curve is the platform's EVRR-K (config/platform_1dof.yaml:
    r = 47 mm, S0 = 259 mm, Q = 10 mm), taken from the model's preset, not a literal."""
    from evrr_control.model.params import platform_mechanism

    out = tmp_path / "exp"
    assert explorer_cli.main(["--out-dir", str(out), "--no-plot"]) == 0
    doc = json.loads((out / "mechanism_explorer.json").read_text())
    base = next(iter(doc["groups"].values()))[0]
    plat = platform_mechanism()
    assert base["S0_mm"] == pytest.approx(plat.S0 * 1e3) == pytest.approx(259.0)
    assert base["r_mm"] == pytest.approx(plat.r * 1e3)
    assert doc["lead_mm"] == pytest.approx(plat.Q * 1e3)
    assert "S0=259 mm" in capsys.readouterr().out
    platform_file = yaml.safe_load((STUDY.parent / "platform_1dof.yaml").read_text())
    assert platform_file["/**"]["ros__parameters"]["model.ball_screw.S0"] == plat.S0


# ------------------------------------------------------------------------------ work limits
FINE_R = {"r_mm": {"min": 25.0, "max": 75.0, "step": 0.5}}


@pytest.mark.parametrize(("changes", "argv", "needle"), [
    ({"simulation": {"dt_s": 1e-9}}, [],
     "invalid simulation.dt_s = 1e-09: allowed in [1e-05, 0.01] s"),
    ({"simulation": {"dt_s": 0.05}}, [],
     "invalid simulation.dt_s = 0.05: allowed in [1e-05, 0.01] s"),
    # A dt_s allowed alone, on a grid allowed alone: together ~6.6e9 design-steps.
    ({"simulation": {"dt_s": 1e-5}, "evrr": FINE_R}, [],
     "invalid simulation.dt_s = 1e-05: allowed >= 1.65e-05 s for this grid: 65919 grid "
     "designs x 100000 time steps (simulation.t_max_s / simulation.dt_s) = 6.59e+09 "
     "design-steps, over the limit of 4e+09"),
    ({"simulation": {"dt_s": 2e-5}}, ["--resolution", "r_mm=0.25"],
     "invalid simulation.dt_s = 2e-05: allowed >= 3.28e-05 s for this grid"),
    ({"simulation": {"dt_s": 1e-5}, "refine": {"enabled": True, "max_evaluations": 10000}}, [],
     "invalid refine.max_evaluations = 10000: allowed an integer in [1, 333] with "
     "simulation.dt_s = 1e-05 s: 10000 evaluations x 2 types x 3 initial angles x 100000 time "
     "steps = 6e+09, over the limit of 2e+08 refinement time steps"),
])
def test_optimize_refuses_more_work_than_its_limits_before_simulating(
        tmp_path, capsys, monkeypatch, changes, argv, needle):
    def must_not_run(*_a, **_k):
        raise AssertionError("the study ran: its work was not checked first")

    monkeypatch.setattr(optimize_cli, "run_study", must_not_run)
    study = write_study(tmp_path, **changes)
    out = tmp_path / "out"
    code = optimize_cli.main(["--study", str(study), "--out-dir", str(out), *argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"optimize: error: {study}: {needle}" in err, err
    assert not out.exists()


def test_the_refinement_limit_does_not_apply_without_refinement(tmp_path):
    from evrr_control.design.study import check_work, load_study

    study = load_study(write_study(tmp_path, simulation={"dt_s": 1e-5},
                                   refine={"enabled": True, "max_evaluations": 10000}))
    check_work(study, refine=False)  # --no-refine: only the grid counts
    with pytest.raises(optimize_cli.StudyError, match=r"refine\.max_evaluations"):
        check_work(study, refine=True)


def test_progress_lines_give_an_eta_on_stderr():
    import io

    from evrr_control.design.optimize import Progress, format_duration

    ticks = iter([100.0, 110.0, 130.0, 400.0])
    buf = io.StringIO()
    bar = Progress("EVRR-K grid", 100, "designs", stream=buf, clock=lambda: next(ticks))
    bar.update(25)
    bar.update(25)
    bar.update(50)
    bar.close()
    assert buf.getvalue().splitlines() == [
        "optimize: EVRR-K grid: 0/100 designs, ETA after the first update",
        "optimize: EVRR-K grid: 25/100 designs (25 %), 10.0 s elapsed, ETA 30.0 s",
        "optimize: EVRR-K grid: 50/100 designs (50 %), 30.0 s elapsed, ETA 30.0 s",
        "optimize: EVRR-K grid: 100/100 designs (100 %), 5 min 00 s elapsed, ETA 0.0 s",
    ]
    assert format_duration(7500.0) == "2 h 05 min" and format_duration(math.inf) == "?"
    silent = io.StringIO()
    Progress("x", 10, "designs", stream=silent, enabled=False).update(10)
    assert silent.getvalue() == ""


def test_optimize_shows_progress_on_stderr_and_keeps_stdout_clean(tmp_path, capsys):
    out = tmp_path / "out"
    assert optimize_cli.main(["--study", str(STUDY), "--out-dir", str(out), "--no-plots",
                              *COARSE]) == 0
    captured = capsys.readouterr()
    progress = [ln for ln in captured.err.splitlines() if ln.startswith("optimize: ")]
    for phase in ("EVRR-K grid (up to 2000 time steps each)",
                  "FRR-K grid (up to 2000 time steps each)", "refinement"):
        assert any(ln.startswith(f"optimize: {phase}: ")
                   and " elapsed, ETA " in ln for ln in progress), (phase, progress)
    assert "ETA" not in captured.out and "optimize:" not in captured.out
    assert captured.out.startswith("Design study 'fullscale'")
    assert f"JSON: {out / 'design_fullscale.json'}" in captured.out
