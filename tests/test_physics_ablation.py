"""physics_ablation: the chain from the shipped model toward the paper's assumptions, its
motor variants, the held-foot take-off on both engines, and the command."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from evrr_control.platform_params import default_platform
from evrr_control.sim_mujoco import ablation as ab
from evrr_control.sim_mujoco.ablation_cli import main

PLATFORM = default_platform()


def test_the_chain_changes_one_thing_per_row() -> None:
    chain = ab.variants(PLATFORM)
    assert [v.name for v in chain][:3] == ["shipped model", "+ screw efficiency 1",
                                           "+ no rail friction"]
    p = [v.platform for v in chain]
    assert p[0] is PLATFORM and p[1].plant_params.screw_efficiency == 1.0
    assert p[2].plant_params.track_viscous == p[2].plant_params.track_coulomb == 0.0
    m0, m12, m15 = (x.motor_params for x in p[2:5])
    for m, f in ((m12, 1.2), (m15, 1.5)):
        assert m.p_peak == pytest.approx(f * m0.p_peak)
        assert m.omega_no_load == pytest.approx(f * m0.omega_no_load)
        assert m.tau_peak == m0.tau_peak
    assert all(v.platform.plant_params == p[2].plant_params for v in chain[3:])


def test_without_back_emf_only_the_torque_and_power_limits_remain() -> None:
    x15 = ab._scaled_motor(PLATFORM.motor_params, 1.5)
    with_emf, without = ab._with_motor(PLATFORM, x15).motor, ab._with_motor(
        PLATFORM, ab._without_back_emf(x15)).motor
    w = np.linspace(0.0, 2.0 * x15.omega_no_load, 400)
    free = np.minimum(x15.tau_peak, x15.p_peak / np.maximum(w, 1e-9))
    got = np.array([without.max_torque(x) for x in w])
    assert np.all(got >= np.array([with_emf.max_torque(x) for x in w]) - 1e-12)
    assert got == pytest.approx(free, rel=2e-4)  # the table's linear pieces of p / omega


def test_the_held_foot_takes_off_at_the_straight_leg_alike_on_both_engines() -> None:
    hp, hm = ab._engines(ab.variants(PLATFORM)[2].platform, -2.27, 5, held=True)
    assert 0.0 < hp < 0.05  # the CoM arrives nearly at rest (J(0) = 0)
    assert hm == pytest.approx(hp, rel=0.02)


def test_the_command_prints_and_writes_the_table(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ablation.md"
    assert main(["--out", str(out)]) == 0
    table = out.read_text()
    assert table in capsys.readouterr().out
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert len(rows) == 1 + 6  # header and the six variants
    values = [[c.strip() for c in r.split("|")[3:5]] for r in rows[1:]]
    heights = [(float(a), float(b)) for a, b in values]
    for plant, mujoco in heights:  # both engines on every row
        assert math.isfinite(plant) and mujoco == pytest.approx(plant, rel=0.02)
    # Every change toward the paper's assumptions raises H (the back-EMF row may not, if
    # the burst never reaches the voltage limit).
    assert all(b[0] >= a[0] - 1e-9 for a, b in itertools.pairwise(heights))
    assert main(["--out", str(out)]) == 2  # an existing --out is refused


def test_bad_input_exits_2_naming_the_option(tmp_path: Path, capsys) -> None:
    assert main(["--q2-0", "-3.1"]) == 2
    assert "--q2-0" in capsys.readouterr().err
    assert main(["--platform", str(tmp_path / "missing.yaml")]) == 2
    assert "--platform" in capsys.readouterr().err


def test_the_readme_table_is_what_the_command_prints(tmp_path: Path) -> None:
    """The README's ablation table is generated (physics_ablation --out), never typed."""
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    start, end = "<!-- physics_ablation:start -->\n", "\n<!-- physics_ablation:end -->"
    assert start in readme and end in readme
    published = readme.split(start, 1)[1].split(end, 1)[0]
    out = tmp_path / "ablation.md"
    assert main(["--out", str(out)]) == 0
    assert published == out.read_text().rstrip("\n"), (
        "README's ablation table differs from `physics_ablation`: regenerate it")
