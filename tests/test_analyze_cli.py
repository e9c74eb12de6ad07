"""analyze: the report and the plot from a recorded jump, and clear failures on bad bags."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from evrr_control.analysis.analyze_cli import EXIT_BAD_INPUT, EXIT_OK, EXIT_PARTIAL, main
from evrr_control.analysis.synthetic import ScriptedJump, scripted_jump
from evrr_control.platform_params import MODEL_PARAM_SPECS
from evrr_control.recording.mcap_bag import BagTopic, McapBagWriter, scan_mcap
from evrr_control.recording.recorder import serialize_for_bag
from evrr_msgs_py.drive import MotorState
from evrr_msgs_py.jump import JumpPhase, PhaseTransition

from evrr_msgs_py import topics

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
KT = 9.37 / 92.0
R, S0, Q = 0.047, 0.259, 0.010


def ratio_paper(q2: float) -> float:
    theta = q2 + math.pi
    return (2 * math.pi * R * (S0 + R) * math.sin(theta)
            / (Q * math.sqrt((S0 + R) ** 2 + R**2 - 2 * R * (S0 + R) * math.cos(theta))))


def write_jump_bag(bag: Path, keep: set[str] | None = None, chunk_size: int = 65536,
                   model_params: bool = True, script: ScriptedJump | None = None,
                   custom: dict[str, str] | None = None):
    """The scripted jump as a bag (`custom`: custom_data on top); returns the events written."""
    custom = dict(custom or {})
    if model_params and "evrr.model_parameters" not in custom:
        custom["evrr.model_parameters"] = json.dumps({s.name: s.default
                                                      for s in MODEL_PARAM_SPECS})
    w = McapBagWriter(bag, chunk_size=chunk_size, custom_data=custom).open()
    events = []
    for ev in scripted_jump(script=script):
        if keep is not None and ev.spec.name not in keep:
            continue
        if not w.has_topic(ev.spec.name):
            w.add_topic(BagTopic.from_msg_type(ev.spec.name, ev.spec.msg_type, [ev.spec.qos]))
        w.write(ev.spec.name, serialize_for_bag(ev.msg), ev.log_time_ns)
        events.append(ev)
    w.close()
    return events


@pytest.fixture(scope="module")
def jump_bag(tmp_path_factory):
    bag = tmp_path_factory.mktemp("analyze") / "bag"
    return bag, write_jump_bag(bag)


def test_report_and_plot_of_a_recorded_jump(jump_bag, tmp_path, capsys):
    bag, events = jump_bag
    png, js = tmp_path / "out" / "jump.png", tmp_path / "out" / "report.json"
    assert main([str(bag), "--png", str(png), "--json", str(js)]) == EXIT_OK
    out = capsys.readouterr().out
    for text in ("peak joint torque", "peak joint speed", "peak joint power", "max motor speed",
                 "take-off angle", "take-off CoM velocity", "estimated jump height H",
                 "time in burst", "report: complete", "the bag's recorded model parameters"):
        assert text in out
    assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 20_000
    result = json.loads(js.read_text())
    assert result["complete"] and result["missing_topics"] == []

    # Independent recomputation of the peak joint torque over the burst window:
    # K_T * Iq * k(q2) with k from the paper's formula.
    from evrr_control.platform_params import default_platform

    tr = default_platform().transmission
    phases = [PhaseTransition.from_msg(e.msg) for e in events if e.spec is topics.JUMP_PHASE]
    t_burst = next(p.stamp_ns for p in phases if p.phase == JumpPhase.BURST)
    t_flight = next(p.stamp_ns for p in phases if p.phase == JumpPhase.FLIGHT)
    states = [MotorState.from_msg(e.msg) for e in events if e.spec is topics.MOTOR_STATE]
    burst = [s for s in states if t_burst <= s.stamp_ns <= t_flight]
    tau = [KT * s.iq_actual * ratio_paper(float(tr.joint_angle(s.motor_angle))) for s in burst]
    assert result["report"]["peak_joint_torque_nm"] == pytest.approx(max(tau), rel=1e-9)
    rpm = max(abs(s.motor_speed) for s in burst) * 60 / (2 * math.pi)
    assert result["report"]["max_motor_speed_rpm"] == pytest.approx(rpm, rel=1e-9)
    assert result["report"]["takeoff_time_s"] == pytest.approx((t_flight - t_burst) * 1e-9)
    assert result["samples"]["count"] == len(states)
    assert result["samples"]["max_gap_periods"] == pytest.approx(1.0)


def test_default_png_next_to_the_bag_and_the_console_script(jump_bag, tmp_path):
    bag, _ = jump_bag
    run = tmp_path / "run"
    shutil.copytree(bag, run / "bag")
    exe = Path(sys.executable).parent / "analyze"
    proc = subprocess.run([str(exe), str(run / "bag")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (run / "jump_analysis.png").is_file()
    assert f"plot: {run / 'jump_analysis.png'}" in proc.stdout


def test_not_a_bag(tmp_path, capsys):
    assert main([str(tmp_path / "missing")]) == EXIT_BAD_INPUT
    assert "no such file or directory" in capsys.readouterr().err
    (tmp_path / "dir").mkdir()
    (tmp_path / "dir" / "notes.txt").write_text("hello")
    assert main([str(tmp_path / "dir")]) == EXIT_BAD_INPUT
    assert "not a rosbag2 bag" in capsys.readouterr().err
    (tmp_path / "junk.mcap").write_bytes(b"this is not an mcap file at all")
    assert main([str(tmp_path / "junk.mcap")]) == EXIT_BAD_INPUT
    assert "not an MCAP file" in capsys.readouterr().err
    (tmp_path / "file.txt").write_text("x")
    assert main([str(tmp_path / "file.txt")]) == EXIT_BAD_INPUT
    assert "not a bag" in capsys.readouterr().err
    # A metadata.yaml that is not rosbag2's, with no .mcap to fall back on.
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "metadata.yaml").write_text("just: text\n")
    assert main([str(tmp_path / "bad")]) == EXIT_BAD_INPUT
    assert "error:" in capsys.readouterr().err


def test_truncated_bag_gives_a_partial_report(tmp_path, capsys):
    bag = tmp_path / "cut"
    write_jump_bag(bag, chunk_size=8192)
    mcap = bag / "cut_0.mcap"
    data = mcap.read_bytes()
    (bag / "metadata.yaml").unlink()  # as after a crash
    mcap.write_bytes(data[: len(data) * 4 // 10])  # the crash came during the flight
    png = tmp_path / "cut.png"
    code = main([str(bag), "--png", str(png)])
    out = capsys.readouterr().out
    assert code == EXIT_PARTIAL
    assert "metadata.yaml missing" in out and "truncated" in out
    assert "PARTIAL report" in out and "landing not finished" in out
    assert png.is_file()  # what there is, is plotted
    # --repair rewrites the bag in place; it then opens in the rosbags reader.
    assert main([str(bag), "--repair", "--no-plot"]) == EXIT_PARTIAL
    assert scan_mcap(mcap).complete and (bag / "metadata.yaml").is_file()
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        assert reader.message_count > 0


def test_bag_cut_only_in_its_summary_still_gives_the_full_report(tmp_path, capsys):
    bag = tmp_path / "tail"
    write_jump_bag(bag)
    mcap = bag / "tail_0.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[:-100])  # footer and part of the summary gone
    code = main([str(bag), "--no-plot"])
    out = capsys.readouterr().out
    assert code == EXIT_OK, out
    assert "read the .mcap directly" in out and "report: complete" in out


def test_missing_topics_give_a_partial_report(tmp_path, capsys):
    bag = tmp_path / "only_motor"
    write_jump_bag(bag, keep={topics.MOTOR_STATE.name})
    png = tmp_path / "m.png"
    assert main([str(bag), "--png", str(png)]) == EXIT_PARTIAL
    out = capsys.readouterr().out
    assert "missing topic(s): /evrr/jump_phase, /evrr/current_command" in out
    assert "take-off from the kinematic estimate" in out
    assert "estimated jump height H" in out and png.is_file()

    bag2 = tmp_path / "only_phases"
    write_jump_bag(bag2, keep={topics.JUMP_PHASE.name})
    assert main([str(bag2), "--png", str(tmp_path / "p.png")]) == EXIT_PARTIAL
    captured = capsys.readouterr()
    assert "no motor_state samples" in captured.out
    assert "no plot" in captured.err and not (tmp_path / "p.png").exists()


def test_model_parameters_from_a_params_file(jump_bag, tmp_path, capsys):
    bag, _ = jump_bag
    good = tmp_path / "model.yaml"
    good.write_text("/**:\n  ros__parameters:\n    model.motor.tau_peak: 18.74\n")
    assert main([str(bag), "--no-plot", "--params-file", str(good), "--json",
                 str(tmp_path / "r.json")]) == EXIT_OK
    doubled = json.loads((tmp_path / "r.json").read_text())["report"]["peak_joint_torque_nm"]
    assert main([str(bag), "--no-plot", "--json", str(tmp_path / "r0.json")]) == EXIT_OK
    base = json.loads((tmp_path / "r0.json").read_text())["report"]["peak_joint_torque_nm"]
    assert doubled == pytest.approx(2 * base)  # K_T = tau_peak / iq_peak doubled
    capsys.readouterr()
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    model.motor.tau_peek: 1.0\n")
    assert main([str(bag), "--no-plot", "--params-file", str(bad)]) == EXIT_BAD_INPUT
    assert "model.motor.tau_peek" in capsys.readouterr().err
    neg = tmp_path / "neg.yaml"
    neg.write_text("/**:\n  ros__parameters:\n    model.leg.m3: -20.0\n")
    assert main([str(bag), "--no-plot", "--params-file", str(neg)]) == EXIT_BAD_INPUT
    assert "model.leg.m3" in capsys.readouterr().err
    assert main([str(bag), "--no-plot", "--min-ratio", "0"]) == EXIT_BAD_INPUT


def test_several_bags_are_reported_and_compared(jump_bag, tmp_path, capsys):
    """analyze BAG BAG --summary --compare-png: each bag's own report, then one row per bag
    with the same figures its single-bag JSON report gives."""
    bag, _ = jump_bag
    weak = tmp_path / "weak" / "bag"
    write_jump_bag(weak, script=ScriptedJump(iq_burst=70.0))
    singles = []
    for b in (bag, weak):
        js = tmp_path / f"{b.parent.name}.json"
        assert main([str(b), "--no-plot", "--json", str(js)]) == EXIT_OK
        singles.append(json.loads(js.read_text())["report"])
    capsys.readouterr()
    csv_path, png = tmp_path / "out" / "runs.csv", tmp_path / "out" / "runs.png"
    assert main([str(bag), str(weak), "--no-plot", "--summary", str(csv_path),
                 "--compare-png", str(png)]) == EXIT_OK
    out = capsys.readouterr().out
    assert out.count("report: complete") == 2 and "Comparison of 2 jumps" in out
    assert "H over 2 jumps" in out
    import csv

    rows = list(csv.DictReader(csv_path.open()))
    assert [r["bag"] for r in rows] == [str(bag), str(weak)]
    for row, single in zip(rows, singles, strict=True):
        assert row["complete"] == "True"
        assert float(row["height_m"]) == pytest.approx(single["estimated_height_m"], rel=1e-12)
        assert float(row["peak_joint_torque_nm"]) == pytest.approx(
            single["peak_joint_torque_nm"], rel=1e-12)
        assert float(row["takeoff_angle_deg"]) == pytest.approx(
            math.degrees(single["takeoff_angle_rad"]), rel=1e-12)
    # 70 A instead of 92 A: a lower jump, and the comparison says so.
    assert float(rows[1]["height_m"]) < float(rows[0]["height_m"])
    assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 20_000


def test_several_bags_bad_input(jump_bag, tmp_path, capsys):
    bag, _ = jump_bag
    # One file name for several reports: refused before anything is read.
    assert main([str(bag), str(bag), "--png", str(tmp_path / "x.png")]) == EXIT_BAD_INPUT
    assert "--png and --json name one file" in capsys.readouterr().err
    # A bag that is not one: named, the others still reported and compared, exit 2.
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a bag")
    csv_path = tmp_path / "runs.csv"
    assert main([str(bag), str(junk), "--no-plot", "--summary", str(csv_path)]) \
        == EXIT_BAD_INPUT
    captured = capsys.readouterr()
    assert "junk.mcap" in captured.err and "Comparison of 1 jump\n" in captured.out
    assert len(csv_path.read_text().splitlines()) == 2  # header + the good bag


# ------------------------------------------------------------------------------ --repair
def _files(bag: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(bag.iterdir())}


def _custom(tau_peak: float = 18.74) -> dict[str, str]:
    """A recording's custom_data whose model differs from the presets (K_T doubled)."""
    model = {s.name: s.default for s in MODEL_PARAM_SPECS}
    model["model.motor.tau_peak"] = tau_peak
    return {"evrr.model_parameters": json.dumps(model), "evrr.clock": "lockstep",
            "evrr.recorded_by": "evrr_control monitor"}


def test_repair_keeps_the_custom_data_and_the_original(tmp_path, capsys):
    """A crashed bag: rewritten with every custom-data record, the original kept; a re-read
    (also of the .mcap alone) uses the bag's own model; a second repair leaves it alone."""
    bag = tmp_path / "cut"
    custom = _custom()
    write_jump_bag(bag, chunk_size=8192, custom=custom)
    mcap = bag / "cut_0.mcap"
    (bag / "metadata.yaml").unlink()
    cut = mcap.read_bytes()[: mcap.stat().st_size * 6 // 10]
    mcap.write_bytes(cut)
    assert main([str(bag), "--no-plot", "--json", str(tmp_path / "before.json")]) \
        == EXIT_PARTIAL
    before = json.loads((tmp_path / "before.json").read_text())
    assert before["model_source"] == "the bag's recorded model parameters"
    capsys.readouterr()

    assert main([str(bag), "--repair", "--no-plot"]) == EXIT_PARTIAL
    out = capsys.readouterr().out
    backup = bag / "cut_0.mcap.truncated"
    assert f"repaired {bag}: " in out and f"the original is kept as {backup}" in out, out
    assert backup.read_bytes() == cut  # the original, byte for byte
    assert scan_mcap(mcap).complete
    assert scan_mcap(mcap).metadata["evrr"] == custom  # in the file ...
    import yaml

    doc = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert doc["custom_data"] == custom  # ... and in metadata.yaml

    # Re-read as a directory (rosbags reader) and as the .mcap alone (scan): the bag's model.
    for path in (bag, mcap):
        js = tmp_path / f"{path.name}.json"
        assert main([str(path), "--no-plot", "--json", str(js)]) == EXIT_PARTIAL
        after = json.loads(js.read_text())
        assert after["model_source"] == "the bag's recorded model parameters", path
        assert after["report"]["peak_joint_torque_nm"] == pytest.approx(
            before["report"]["peak_joint_torque_nm"], rel=1e-12)
    capsys.readouterr()

    # A second repair, of the directory or of the .mcap inside it: intact, nothing touched.
    files = _files(bag)
    for path in (bag, mcap):
        assert main([str(path), "--repair", "--no-plot"]) == EXIT_PARTIAL
        out = capsys.readouterr().out
        assert f"intact: {bag} " in out and "nothing to repair, left as it is" in out, out
        assert _files(bag) == files


def test_repair_leaves_an_intact_bag_alone(jump_bag, tmp_path, capsys):
    src, _ = jump_bag
    bag = tmp_path / "bag"
    shutil.copytree(src, bag)
    files = _files(bag)
    for path in (bag, bag / "bag_0.mcap"):
        assert main([str(path), "--repair", "--no-plot"]) == EXIT_OK
        out = capsys.readouterr().out
        assert f"intact: {bag} (bag_0.mcap complete, metadata.yaml matches it" in out, out
        assert "repaired" not in out
        assert _files(bag) == files  # not rewritten, no backup needed


def test_repair_of_a_complete_mcap_writes_only_its_metadata(tmp_path, capsys):
    bag = tmp_path / "bag"
    custom = _custom()
    write_jump_bag(bag, custom=custom)
    mcap_bytes = (bag / "bag_0.mcap").read_bytes()
    meta = bag / "metadata.yaml"
    stale = meta.read_text().replace("message_count:", "message_count: 1\n  was:", 1)
    meta.write_text(stale)  # a metadata.yaml that does not describe the file
    assert main([str(bag), "--repair", "--no-plot"]) == EXIT_OK
    out = capsys.readouterr().out
    assert "metadata.yaml counts 1 messages, bag_0.mcap holds" in out, out
    assert f"bag_0.mcap untouched; the previous metadata.yaml is kept as {meta}.bak" in out
    assert (bag / "bag_0.mcap").read_bytes() == mcap_bytes
    assert (bag / "metadata.yaml.bak").read_text() == stale
    import yaml

    doc = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
    assert doc["custom_data"] == custom
    meta.unlink()  # as after a crash between the footer and metadata.yaml
    assert main([str(bag), "--repair", "--no-plot"]) == EXIT_OK
    assert "metadata.yaml missing; wrote metadata.yaml" in capsys.readouterr().out
    assert (bag / "bag_0.mcap").read_bytes() == mcap_bytes
    assert main([str(bag), "--repair", "--no-plot"]) == EXIT_OK
    assert "intact: " in capsys.readouterr().out


def test_repair_refuses_what_is_not_one_bag(jump_bag, tmp_path, capsys):
    src, _ = jump_bag
    expected = "expected a bag directory holding one .mcap file, or the .mcap file inside one"
    two = tmp_path / "two"
    two.mkdir()
    shutil.copy(src / "bag_0.mcap", two / "a.mcap")
    shutil.copy(src / "bag_0.mcap", two / "b.mcap")
    (tmp_path / "empty").mkdir()
    (tmp_path / "notes.txt").write_text("x")
    cases = [(two / "a.mcap", f"{two}: 2 .mcap files (a.mcap, b.mcap); {expected}"),
             (two, f"{two}: 2 .mcap files"),
             (tmp_path / "empty", f"{tmp_path / 'empty'}: no .mcap file to repair ({expected})"),
             (tmp_path / "notes.txt", f"{tmp_path / 'notes.txt'}: not a directory or an .mcap "
                                      f"file ({expected})"),
             (tmp_path / "missing", f"{tmp_path / 'missing'}: no such file or directory")]
    for path, message in cases:
        assert main([str(path), "--repair", "--no-plot"]) == EXIT_BAD_INPUT, path
        err = capsys.readouterr().err
        assert f"error: --repair: {message}" in err, err
    assert sorted(p.name for p in two.iterdir()) == ["a.mcap", "b.mcap"]  # nothing written


def test_a_bag_with_two_sources_on_the_motor_state_is_flagged(tmp_path, capsys):
    """Two pipelines on one domain: a second driver's states (its own, earlier stamps)
    interleaved with the first's in the recording; analyze says so."""
    bag = tmp_path / "mixed"
    w = McapBagWriter(bag, custom_data={}).open()
    spec = topics.MOTOR_STATE
    w.add_topic(BagTopic.from_msg_type(spec.name, spec.msg_type, [spec.qos]))
    for i in range(200):  # driver A from t = 10 s, driver B from t = 3 s, both at 1 kHz
        for epoch in (10_000_000_000, 3_000_000_000):
            stamp = epoch + i * 1_000_000
            w.write(spec.name, serialize_for_bag(MotorState(stamp, 0.1, 0.0, 0.0).to_msg()),
                    10_000_000_000 + i * 1_000_000)
    w.close()
    main([str(bag), "--no-plot"])
    out = capsys.readouterr().out
    assert "two sources on /evrr/motor_state? 200 stamp(s) do not advance" in out, out

    single = tmp_path / "single"
    write_jump_bag(single)
    main([str(single), "--no-plot"])
    assert "two sources" not in capsys.readouterr().out
