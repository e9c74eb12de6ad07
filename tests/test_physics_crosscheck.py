"""physics_crosscheck: the same open-loop burst on the project's plant and on MuJoCo, within
its targets (take-off time 2 ms, angle 0.01 rad, CoM velocity 1 %, H 2 %); the command's
outputs and exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from evrr_control.platform_params import default_platform
from evrr_control.sim_mujoco import crosscheck as cc
from evrr_control.sim_mujoco.crosscheck_cli import main

REPO = Path(__file__).resolve().parents[1]
PLATFORM_YAML = REPO / "config" / "platform_1dof.yaml"


@pytest.fixture(scope="module")
def result() -> cc.CrosscheckResult:
    return cc.crosscheck(default_platform(), -2.27)


def test_the_engines_agree_within_the_targets(result: cc.CrosscheckResult) -> None:
    assert result.passed, result.failed_targets()
    p, m = result.plant, result.mujoco
    assert p.takeoff is not None and m.takeoff is not None
    # The shipped burst: take-off before the straight leg (evrr_model.md §10), ~0.24 s.
    assert 0.2 < p.takeoff.t < 0.3 and -1.0 < p.takeoff.q2 < -0.3
    assert 0.25 < p.height < 0.4
    # Far inside the targets (measured ~1e-7): each check is of the order of its target.
    for target, a, b, diff, ok in result.checks():
        assert ok and abs(diff) < target.limit / 100, (target.name, a, b, diff)
    # Neither engine creates or loses energy to take-off (drive and friction work balance).
    for run in (p, m):
        assert abs(run.balance.relative_residual) < 1e-4, run.name


def test_the_burst_ends_at_take_off_and_flies_to_the_apex(result: cc.CrosscheckResult) -> None:
    for run in (result.plant, result.mujoco):
        tr = run.trace
        i, j = run.takeoff.samples
        assert tr["iq"][j] > 0.0 and (tr["iq"][j + 1:] == 0.0).all()  # ballistic after it
        assert tr["ground_force"][i] > 0.0 and tr["ground_force"][j] == 0.0
        assert tr.apex_index > j and tr["y_com_dot"][tr.apex_index - 1] > 0.0
        assert tr["iq"][1] == pytest.approx(92.0)  # the peak current at standstill


def test_the_cli_writes_json_and_png_and_exits_0(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["--platform", str(PLATFORM_YAML), "--out-dir", str(out)]) == 0
    doc = json.loads((out / "crosscheck.json").read_text())
    assert doc["pass"] is True and doc["platform"] == str(PLATFORM_YAML)
    assert set(doc["targets"]) == {"takeoff_time", "takeoff_angle", "com_velocity", "height"}
    for name, t in doc["targets"].items():
        assert t["pass"] and abs(t["difference"]) <= t["limit"], name
    for engine in ("plant", "mujoco"):
        e = doc["engines"][engine]
        assert e["took_off"] and e["height_H_m"] > 0.0
        assert {"takeoff_time_s", "takeoff_angle_rad", "com_velocity_m_s"} <= set(e)
    assert (out / "crosscheck.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_json_goes_where_asked(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    out, js = tmp_path / "out", tmp_path / "elsewhere" / "x.json"
    assert main(["--out-dir", str(out), "--json", str(js), "--q2-0", "-1.9"]) == 0
    assert json.loads(js.read_text())["q2_0_rad"] == -1.9  # the default platform file found
    assert (out / "crosscheck.png").is_file() and not (out / "crosscheck.json").exists()


def test_the_command_runs_as_a_module_and_exits_2_on_bad_input(tmp_path: Path) -> None:
    run = subprocess.run([sys.executable, "-m", "evrr_control.sim_mujoco.crosscheck_cli",
                          "--q2-0", "-3.0", "--out-dir", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert run.returncode == 2 and "--q2-0" in run.stderr, run.stderr
    assert not (tmp_path / "out").exists()


def _bad(tmp_path: Path, capsys: pytest.CaptureFixture, *args: str) -> str:
    code = main([*args, "--out-dir", str(tmp_path / "never")]) if "--out-dir" not in args \
        else main(list(args))
    err = capsys.readouterr().err
    assert code == 2, err
    assert not (tmp_path / "never").exists()
    return err


@pytest.mark.parametrize("value", ["-3.0", "-0.01", "nan", "0.5"])
def test_a_start_angle_outside_the_knee_range_exits_2(tmp_path: Path, capsys, value: str) -> None:
    assert "--q2-0" in _bad(tmp_path, capsys, "--q2-0", value)


def test_a_bad_platform_file_exits_2_naming_it(tmp_path: Path, capsys) -> None:
    missing = tmp_path / "nope.yaml"
    assert "--platform" in _bad(tmp_path, capsys, "--platform", str(missing))
    driver = REPO / "config" / "driver.yaml"  # a params file, but no platform in it
    assert "no 'model.*' parameters" in _bad(tmp_path, capsys, "--platform", str(driver))
    typo = tmp_path / "typo.yaml"
    typo.write_text("/**:\n  ros__parameters:\n    model.leg.mass: 3.0\n")
    assert "model.leg.mass" in _bad(tmp_path, capsys, "--platform", str(typo))
    uneven = tmp_path / "uneven.yaml"
    uneven.write_text("/**:\n  ros__parameters:\n    model.leg.l2: 0.40\n")
    err = _bad(tmp_path, capsys, "--platform", str(uneven))
    assert "--platform" in err and "l1 = l2" in err


def test_a_non_empty_out_dir_exits_2(tmp_path: Path, capsys) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "old.txt").write_text("x")
    assert "--out-dir" in _bad(tmp_path, capsys, "--out-dir", str(tmp_path / "full"))


def test_missing_mujoco_exits_2_saying_pip_install_mujoco(tmp_path: Path, capsys,
                                                          monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "mujoco", None)
    assert "pip install mujoco" in _bad(tmp_path, capsys)


def test_a_missed_target_exits_1_naming_it(tmp_path: Path, capsys, monkeypatch) -> None:
    """A target too tight for any two engines (0 s) must fail the run, named; the targets
    themselves are never widened."""
    strict = tuple(cc.Target(t.name, 0.0, t.unit, t.relative) if t.name == "takeoff_time"
                   else t for t in cc.TARGETS)
    monkeypatch.setattr(cc, "TARGETS", strict)
    monkeypatch.setattr("evrr_control.sim_mujoco.crosscheck_plot.write_overlay",
                        lambda result, path: path)  # the PNG is not what this is about
    assert main(["--out-dir", str(tmp_path / "out")]) == 1
    assert "takeoff_time" in capsys.readouterr().err
    assert json.loads((tmp_path / "out" / "crosscheck.json").read_text())["pass"] is False
