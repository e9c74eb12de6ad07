"""analyze --filmstrip: the jump rendered offscreen by MuJoCo (OSMesa) as five labelled
frames, from the ground truth or from the motor state; clear refusals without the data or the
renderer; evrr_jump keeps its run when the filmstrip cannot be made."""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from evrr_control.analysis import analyze_cli
from evrr_control.analysis.analyze_cli import EXIT_FILMSTRIP, EXIT_OK, EXIT_PARTIAL, main
from evrr_control.sim_mujoco import filmstrip
from evrr_control.sim_mujoco.filmstrip import FRAME_H, FRAME_W, RendererUnavailableError, frame_box

from evrr_msgs_py import topics
from tests.test_analyze_cli import write_jump_bag

ANALYZE = Path(sys.executable).parent / "analyze"
HAS_OSMESA = ctypes.util.find_library("OSMesa") is not None


@pytest.fixture
def osmesa() -> None:
    """The renderer's library: ros2_ws/evrr setup installs it (as root, as CI runs); a missing
    one is a failed set-up, not a reason to skip."""
    assert HAS_OSMESA, "libOSMesa missing: apt-get install libosmesa6 (ros2_ws/evrr setup does it as root)"
ENCODER_TOPICS = {topics.MOTOR_STATE.name, topics.JUMP_PHASE.name, topics.CURRENT_COMMAND.name}


def run_analyze(*args: str, env: dict[str, str] | None = None,
                python: str | None = None) -> subprocess.CompletedProcess:
    """analyze in a process of its own: MuJoCo picks its GL backend at its first import, so
    in-process rendering would depend on which test imported mujoco first."""
    base = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    base.update(env or {})
    cmd = [str(ANALYZE), *args] if python is None else [sys.executable, "-c", python, *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=base)


def frames_of(png: Path, n: int = 5) -> list[np.ndarray]:
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
    out = []
    for i in range(n):
        x0, y0, x1, y1 = frame_box(i)
        out.append(img[y0:y1, x0:x1])
    assert img.shape[1] >= frame_box(n - 1)[2], "fewer frames than expected"
    return out


@pytest.mark.parametrize("source", ["truth", "encoder"])
def test_filmstrip_of_a_jump_has_five_distinct_frames(source: str, tmp_path, osmesa) -> None:
    """Each frame region holds a drawing (not blank), and every two frames differ: the leg
    moves between crouch, burst, take-off, apex and touchdown. The default path is next to
    the bag's plot."""
    run = tmp_path / "run"
    write_jump_bag(run / "bag", keep=None if source == "truth" else ENCODER_TOPICS)
    proc = run_analyze(str(run / "bag"), "--filmstrip")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    png = run / "jump_filmstrip.png"
    assert f"filmstrip: {png}" in proc.stdout and (run / "jump_analysis.png").is_file()
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    frames = frames_of(png)
    for i, f in enumerate(frames):
        assert f.shape == (FRAME_H, FRAME_W, 3)
        assert f.std() > 10.0, f"frame {i} is blank"
    for i in range(5):
        for j in range(i + 1, 5):
            diff = np.abs(frames[i] - frames[j])
            changed = np.count_nonzero(diff.max(axis=2) > 30)
            assert changed > 500, f"frames {i} and {j} differ in only {changed} pixels"
    # The apex frame's drawing reaches higher than the crouch's: more lit pixels in its top
    # third (the torso up there), where the crouch has only the ruler.
    def lit_top(f: np.ndarray) -> int:
        return int(np.count_nonzero(f[: FRAME_H // 3].max(axis=2) > 60))
    assert lit_top(frames[3]) > lit_top(frames[0]) + 200


def test_filmstrip_to_a_given_path_with_no_plot(tmp_path, osmesa) -> None:
    bag = tmp_path / "bag"
    write_jump_bag(bag)
    out = tmp_path / "pics" / "strip.png"
    proc = run_analyze(str(bag), "--no-plot", "--filmstrip", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert out.is_file() and not (tmp_path / "jump_analysis.png").exists()


def test_a_bag_without_knee_or_torso_data_names_what_is_missing(tmp_path, capsys) -> None:
    bag = tmp_path / "phases" / "bag"
    write_jump_bag(bag, keep={topics.JUMP_PHASE.name})
    code = main([str(bag), "--no-plot", "--filmstrip"])
    err = capsys.readouterr().err
    assert code == EXIT_PARTIAL  # non-zero; the report is partial as well
    assert ("error: no filmstrip: the bag has neither /evrr/sim_truth (the knee angle q2 and "
            "the torso height hip_height) nor /evrr/motor_state") in err, err
    assert not (tmp_path / "phases" / "jump_filmstrip.png").exists()


def test_motor_states_without_a_take_off_name_what_is_missing(tmp_path, capsys) -> None:
    from evrr_control.analysis.synthetic import ScriptedJump

    bag = tmp_path / "weak"
    write_jump_bag(bag, keep=ENCODER_TOPICS, script=ScriptedJump(iq_burst=0.0, max_s=0.5))
    main([str(bag), "--no-plot", "--filmstrip", str(tmp_path / "f.png")])
    err = capsys.readouterr().err
    assert "error: no filmstrip: no take-off in /evrr/motor_state and no /evrr/sim_truth" in err
    assert not (tmp_path / "f.png").exists()


def _blocked(module: str) -> str:
    """analyze with `module` unimportable, as on a machine without it."""
    return (f"import sys; sys.modules[{module!r}] = None; "
            "from evrr_control.analysis.analyze_cli import main; sys.exit(main(sys.argv[1:]))")


@pytest.mark.parametrize(("blocked", "needle"), [
    ("mujoco", "the filmstrip needs the mujoco package"),
    ("OpenGL.osmesa", "MuJoCo cannot render offscreen (MUJOCO_GL=osmesa"),
])
def test_without_mujoco_or_osmesa_the_message_says_how_to_install(blocked, needle,
                                                                  tmp_path) -> None:
    bag = tmp_path / "bag"
    write_jump_bag(bag)
    out = tmp_path / "f.png"
    proc = run_analyze(str(bag), "--no-plot", "--filmstrip", str(out), python=_blocked(blocked))
    assert proc.returncode == EXIT_FILMSTRIP, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "report: complete" in proc.stdout  # the report is still whole
    assert needle in proc.stderr, proc.stderr
    assert "pip install mujoco" in proc.stderr and "apt-get install libosmesa6" in proc.stderr
    assert not out.exists()


def test_several_bags_take_no_single_filmstrip_path(tmp_path, capsys) -> None:
    assert main([str(tmp_path / "a"), str(tmp_path / "b"), "--filmstrip",
                 str(tmp_path / "x.png")]) == 2
    assert "name one file (so does --filmstrip PATH)" in capsys.readouterr().err


def test_evrr_jump_warns_and_keeps_its_run_when_the_filmstrip_fails(tmp_path, monkeypatch,
                                                                    capsys) -> None:
    """The main job's analysis step: a renderer that is not there is a warning, the run's
    exit code stays 0 and the plot is written."""
    from evrr_drivers.jump_cli import analyse

    def unavailable() -> None:
        raise RendererUnavailableError(f"no GL here; install: {filmstrip.RENDER_HINT}")

    monkeypatch.setattr(filmstrip, "_import_for_rendering", unavailable)
    run = tmp_path / "run"
    write_jump_bag(run / "bag")
    assert analyse(run / "bag", run) == EXIT_OK
    captured = capsys.readouterr()
    assert "apt-get install libosmesa6" in captured.err
    assert "[evrr_jump] warning: no filmstrip" in captured.err
    assert f"[evrr_jump] plot: {run / 'jump_analysis.png'}" in captured.out
    assert (run / "jump_analysis.png").is_file()
    assert not (run / analyze_cli.FILMSTRIP_NAME).exists()
