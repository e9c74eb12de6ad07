"""evrr_jump / evrr_launch on bad input: `--set` overrides parsed and named, a node that refuses
its configuration makes the whole command exit 2 with the node's own words (real processes)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from evrr_drivers.bringup import check_clock, jump_pipeline, parse_overrides

from tests.support.ros_processes import REPO_ROOT, VENV_BIN, ros_env


def test_overrides_parse_into_node_sections() -> None:
    extra = parse_overrides(["driver_node:watchdog_ms=20", "driver_node:canopen.emulate=true",
                             "jump_controller:q2_0=-2.0", "monitor:bag_dir=/tmp/x=y"])
    assert extra == {"driver_node": {"watchdog_ms": "20", "canopen.emulate": "true"},
                     "jump_controller": {"q2_0": "-2.0"}, "monitor": {"bag_dir": "/tmp/x=y"}}
    # They reach the processes as node-scoped -p (which beat the params files' sections).
    specs = jump_pipeline(extra=extra)
    args = next(s for s in specs if s.name == "jump_pipeline").ros_args()
    assert "driver_node:watchdog_ms:=20" in args and "jump_controller:q2_0:=-2.0" in args


@pytest.mark.parametrize("item", ["watchdog_ms=20", "driver:watchdog_ms=20",
                                  "driver_node:watchdog_ms", "driver_node:=3"])
def test_malformed_overrides_are_named(item: str) -> None:
    with pytest.raises(ValueError, match="expected NODE:PARAM=VALUE"):
        parse_overrides([item])


@pytest.mark.parametrize("exe", ["evrr_jump", "evrr_launch"])
def test_a_refused_configuration_exits_2_with_the_cause(exe: str, tmp_path,
                                                        ros_domain: int) -> None:
    extra = ["--out-dir", str(tmp_path / "run"), "--no-plot"] if exe == "evrr_jump" else \
        ["--log-dir", str(tmp_path / "logs"), "--bag-dir", str(tmp_path / "bag")]
    # Each value fits its table (a --set that does not is refused before anything starts):
    # only the node sees that the two priorities do not fit together.
    proc = subprocess.run([str(VENV_BIN / exe), "--set", "driver_node:sched_priority=30",
                           *extra],
                          cwd=REPO_ROOT, env=ros_env(ros_domain, EVRR_EXIT_WITH_PARENT="1"),
                          capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out[-3000:]
    assert "jump_pipeline" in out and "exited" in out, out[-3000:]
    if exe == "evrr_jump":  # the node's own error text, not only "see its log"
        assert "executor_sched_priority (40) must be below sched_priority (30)" in out, \
            out[-3000:]


def test_a_malformed_override_exits_2_before_anything_starts(tmp_path) -> None:
    proc = subprocess.run([str(VENV_BIN / "evrr_jump"), "--set", "bogus", "--out-dir",
                           str(tmp_path / "run")], cwd=REPO_ROOT, env=ros_env(0),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--set 'bogus'" in proc.stderr, proc.stderr
    assert not (tmp_path / "run").exists()


def test_lockstep_pipeline_sets_the_clock_its_participants_and_sim_time_everywhere() -> None:
    specs = {s.name: s for s in jump_pipeline(form="processes", clock="lockstep",
                                              operators=["evrr_jump_operator"])}
    driver = specs["driver_node"].ros_args()
    assert "driver_node:clock:=lockstep" in driver
    assert ("driver_node:lockstep.participants:=['monitor', 'jump_controller', "
            "'evrr_jump_operator']") in driver
    assert "driver_node:lockstep.command_source:=jump_controller" in driver
    for name in ("driver_node", "jump_controller", "monitor"):
        assert f"{name}:use_sim_time:=true" in specs[name].ros_args(), name
    composed = {s.name: s for s in jump_pipeline(form="composed", clock="lockstep")}
    args = composed["jump_pipeline"].ros_args()
    assert "driver_node:lockstep.participants:=['monitor']" in args
    assert "driver_node:lockstep.command_source:=''" in args
    assert "jump_controller:use_sim_time:=true" in args
    # Real time (the default): nothing of the sort.
    plain = " ".join(a for s in jump_pipeline() for a in s.ros_args())
    assert "use_sim_time" not in plain and "lockstep" not in plain


@pytest.mark.parametrize(("params", "needle"), [
    ({"driver_node": {}, "jump_controller": {}, "monitor": {"use_sim_time": "true"}},
     "monitor:use_sim_time=true without the driver's lockstep clock"),
    ({"driver_node": {"clock": "lockstep", "use_sim_time": "true"},
      "jump_controller": {"use_sim_time": "true"}, "monitor": {}},
     "monitor is not on simulation time"),
])
def test_one_clock_for_the_whole_pipeline(params, needle) -> None:
    with pytest.raises(ValueError, match=needle):
        check_clock(params)


@pytest.mark.parametrize(("argv", "needle"), [
    (["--clock", "lockstep", "--backend", "canopen"],
     "parameter 'clock' = 'lockstep' needs a simulated drive"),
    (["--real-time-factor", "2"], "--real-time-factor needs --clock lockstep"),
    (["--clock", "lockstep", "--real-time-factor", "-1"], "a number >= 0"),
    (["--clock", "lockstep", "--real-time-factor", "nan"], "a number >= 0"),
    (["--clock", "lockstep", "--start-at", "0.05"], "need 0 < position_at"),
    (["--set", "monitor:use_sim_time=true"], "without the driver's lockstep clock"),
])
def test_bad_clock_settings_exit_2_before_anything_moves(argv, needle, tmp_path,
                                                         ros_domain: int) -> None:
    proc = subprocess.run([str(VENV_BIN / "evrr_jump"), *argv, "--out-dir",
                           str(tmp_path / "run"), "--no-plot"], cwd=REPO_ROOT,
                          env=ros_env(ros_domain, EVRR_EXIT_WITH_PARENT="1"),
                          capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out[-3000:]
    assert needle in out, out[-3000:]
    assert "-> positioning" not in out  # nothing moved


def _tree(root: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


@pytest.mark.parametrize("case", ["earlier_run", "other_files", "a_file"])
def test_a_used_out_dir_is_refused_before_anything_is_touched(case: str, tmp_path,
                                                              ros_domain: int) -> None:
    """--out-dir of an earlier run (or any non-empty directory, or a file): exit 2 naming it,
    before any log is opened; the earlier files stay byte for byte, no old bag is reported."""
    run = tmp_path / "run"
    if case == "a_file":
        run.write_text("not a directory")
        needle = f"error: --out-dir {run} exists and is not a directory"
    else:
        run.mkdir()
        if case == "earlier_run":
            (run / "logs").mkdir()
            (run / "logs" / "jump_pipeline.log").write_text("the earlier run's log\n")
            (run / "bag").mkdir()
            (run / "bag" / "bag_0.mcap").write_bytes(b"\x89MCAP0\r\nearlier")
            (run / "jump_analysis.png").write_bytes(b"png")
            needle = f"error: --out-dir {run} already holds a run (bag, jump_analysis.png, logs)"
        else:
            (run / "notes.txt").write_text("mine")
            needle = f"error: --out-dir {run} is not empty (notes.txt)"
    before = _tree(tmp_path)
    proc = subprocess.run([str(VENV_BIN / "evrr_jump"), "--out-dir", str(run), "--no-plot"],
                          cwd=REPO_ROOT, env=ros_env(ros_domain, EVRR_EXIT_WITH_PARENT="1"),
                          capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out[-3000:]
    assert needle in proc.stderr, out[-3000:]
    assert "leave --out-dir out for a new runs/<UTC time>" in proc.stderr
    assert "starting pipeline" not in out and "[evrr_jump] bag:" not in out, out[-3000:]
    assert _tree(tmp_path) == before  # nothing created, nothing changed


def test_the_default_run_dir_never_reuses_an_earlier_one(tmp_path) -> None:
    from evrr_drivers.jump_cli import claim_out_dir, new_run_dir

    first = new_run_dir(tmp_path)
    assert first.parent == tmp_path and not first.exists()
    assert claim_out_dir(first) == "" and (first / "logs").is_dir()
    second = new_run_dir(tmp_path)  # the same second or not: a directory of its own
    assert second != first and not second.exists()
    # Two runs claiming one directory: the second is refused.
    assert "already holds a run (logs)" in claim_out_dir(first)


# --------------------------------------------------------------------------- a node's words, whole
def test_a_nodes_error_messages_are_taken_whole_from_its_output() -> None:
    from evrr_drivers.launcher import node_errors

    log = ("[INFO] [1.0] [monitor]: monitoring\n"
           "error: node '/jump_controller': invalid jump controller parameters (2 problems):\n"
           "  - 'iq_peak' (150 A) must not exceed the drive's current limit 'iq_limit_a'\n"
           "  - 'q2_flight' (-0.01 rad) must lie inside the joint range\n"
           "[INFO] [2.0] [driver_node]: shutdown\n"
           "  an indented line after a log record is not part of the error\n"
           "error: a second message\n")
    assert node_errors(log) == [
        "error: node '/jump_controller': invalid jump controller parameters (2 problems):\n"
        "  - 'iq_peak' (150 A) must not exceed the drive's current limit 'iq_limit_a'\n"
        "  - 'q2_flight' (-0.01 rad) must lie inside the joint range",
        "error: a second message"]


REFUSALS = {
    "one_problem": (["jump_controller:iq_peak=150"],
                    ["invalid jump controller parameter: 'iq_peak' (150 A) must not exceed the "
                     "drive's current limit 'iq_limit_a' (92 A)"]),
    "three_problems": (["jump_controller:iq_peak=150", "jump_controller:q2_flight=-0.01"],
                       ["invalid jump controller parameters (3 problems):",
                        "  - 'iq_peak' (150 A) must not exceed the drive's current limit",
                        "  - 'q2_flight' (-0.01 rad) must lie inside the joint range",
                        "  - 'q2_flight' (-0.01 rad) must lie between the joint hard stops"]),
}


@pytest.mark.parametrize("case", sorted(REFUSALS))
@pytest.mark.parametrize("exe", ["evrr_jump", "evrr_launch"])
def test_a_refusal_reaches_the_user_whole_with_its_reasons(exe: str, case: str, tmp_path,
                                                           ros_domain: int) -> None:
    """The controller's refusal, one line or several, appears whole in the command's own
    stderr (evrr_launch with --log-dir: the nodes' output is only in their logs)."""
    overrides, needles = REFUSALS[case]
    extra = ["--out-dir", str(tmp_path / "run"), "--no-plot"] if exe == "evrr_jump" else \
        ["--log-dir", str(tmp_path / "logs"), "--bag-dir", str(tmp_path / "bag")]
    sets = [a for o in overrides for a in ("--set", o)]
    proc = subprocess.run([str(VENV_BIN / exe), *sets, *extra], cwd=REPO_ROOT,
                          env=ros_env(ros_domain, EVRR_EXIT_WITH_PARENT="1"),
                          capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out[-3000:]
    assert "error: node 'jump_pipeline' exited with 2" in proc.stderr, out[-3000:]
    assert all(n in proc.stderr for n in needles), proc.stderr[-3000:]
    assert "-> positioning" not in out  # nothing moved


# --------------------------------------------------------------------------- options
@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_a_timeout_that_is_not_a_positive_number_exits_2_naming_it(value: str, tmp_path,
                                                                   ros_domain: int) -> None:
    proc = subprocess.run([str(VENV_BIN / "evrr_jump"), "--timeout", value, "--out-dir",
                           str(tmp_path / "run"), "--no-plot"], cwd=REPO_ROOT,
                          env=ros_env(ros_domain, EVRR_EXIT_WITH_PARENT="1"),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert (f"evrr_jump: error: --timeout {float(value)!r}: seconds for the whole job, a "
            "finite number > 0") in proc.stderr, proc.stderr
    assert "starting pipeline" not in proc.stdout and not (tmp_path / "run").exists()


def _option_help(text: str) -> dict[str, str]:
    """argparse's help: option -> its help text (the lines under 'options:')."""
    body = text.split("\noptions:\n", 1)[1].split("\n\n", 1)[0]
    helps: dict[str, str] = {}
    option = ""
    for line in body.splitlines():
        stripped = line.strip()
        if line.startswith("  -"):
            option, _, rest = stripped.partition("  ")
            option = option.split()[0].rstrip(",")
            helps[option] = rest.strip()
        elif option:
            helps[option] = (helps[option] + " " + stripped).strip()
    return helps


@pytest.mark.parametrize("exe", ["evrr_jump", "evrr_launch"])
def test_help_gives_every_option_its_meaning_and_default_and_the_exit_codes(exe, capsys):
    from evrr_drivers import jump_cli, launcher

    main = jump_cli.main if exe == "evrr_jump" else launcher.main
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    text = capsys.readouterr().out
    helps = _option_help(text)
    assert {"--backend", "--pipeline", "--clock", "--config-dir", "--set"} <= set(helps)
    if exe == "evrr_jump":
        assert {"--no-plot", "--timeout", "--out-dir"} <= set(helps)
    undocumented = [o for o, h in helps.items() if o != "-h" and "default" not in h]
    assert not undocumented, {o: helps[o] for o in undocumented}
    assert "(default: sim)" in helps["--backend"] and "canopen" in helps["--backend"]
    assert "(default: composed)" in helps["--pipeline"]
    codes = text.split("\nexit codes:\n", 1)[1]
    assert all(f"\n  {c} " in "\n" + codes for c in ("0", "1", "2")), codes
    if exe == "evrr_launch":
        # The default form is composed: the description must not say "as processes" alone.
        assert "jump_pipeline (driver_node and jump_controller composed" in text
        assert "/evrr/jump_command" in text and "auto_start=true" in text  # how to jump
    else:
        assert "(default: 60)" in helps["--timeout"]
