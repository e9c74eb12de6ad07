"""The README's performance tables are what tests/benchmarks/readme_tables.py renders from the
published benchmark JSON (tests/benchmarks/published/), never typed; `run_all --publish` is the
one way to change them. No benchmark runs here."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from tests.benchmarks import readme_tables, run_all

PUBLISHED = readme_tables.PUBLISHED_DIR
README = readme_tables.README


def test_the_readme_tables_are_the_published_snapshot():
    assert readme_tables.differences(README, PUBLISHED) == [], (
        "README's bench: tables differ from tests/benchmarks/published/: run "
        "`bash ros2_ws/evrr bench --publish` (or python -m tests.benchmarks.readme_tables)")


def test_every_marker_in_the_readme_is_a_known_table():
    text = README.read_text()
    names = set(re.findall(r"<!-- bench:([\w-]+):start -->", text))
    assert names == set(readme_tables.BLOCKS)
    for name in names:
        start, end = readme_tables.markers(name)
        assert text.count(start) == 1 and text.count(end) == 1


def test_every_table_says_where_its_numbers_came_from():
    index = json.loads((PUBLISHED / readme_tables.INDEX).read_text())
    blocks = readme_tables.blocks_in(README.read_text())
    for name, (bench, _) in readme_tables.BLOCKS.items():
        entry = index[bench]
        assert entry["commit"] and entry["started_utc"] and len(entry["loadavg_before"]) == 3
        first = blocks[name].splitlines()[0]
        assert f"published/{bench}.json" in first and entry["commit"] in first
        assert entry["started_utc"] in first and "load average" in first


def test_a_hand_edit_of_a_number_is_caught(tmp_path: Path):
    readme = tmp_path / "README.md"
    text = README.read_text()
    body = readme_tables.blocks_in(text)["axes"]
    edited = re.sub(r"\d", lambda m: str((int(m.group()) + 1) % 10), body.splitlines()[-1],
                    count=1)
    readme.write_text(text.replace(body, body.replace(body.splitlines()[-1], edited)))
    assert readme_tables.differences(readme, PUBLISHED) == ["axes"]
    assert readme_tables.write_readme(readme, PUBLISHED) == ["axes"]
    assert readme.read_text() == text  # only the block, restored


def _snapshot(tmp_path: Path) -> tuple[Path, Path]:
    published = tmp_path / "published"
    shutil.copytree(PUBLISHED, published)
    readme = tmp_path / "README.md"
    readme.write_text(README.read_text())
    return published, readme


def _report(tmp_path: Path, name: str, ok: bool = True) -> dict:
    """run_all's report of a run of one benchmark that wrote the published JSON again."""
    out = tmp_path / "results" / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(PUBLISHED / f"{name}.json", out)
    outcome = run_all.Outcome(name, ok, 0, 1.0, str(out), "", "s",
                              command=f"python -m tests.benchmarks.{name}", quick=True,
                              started_utc="2000-01-01 00:00 UTC", loadavg_before=[9.0, 1, 1],
                              loadavg_after=[8.0, 1, 1])
    return {"ok": ok, "quick": True, "cpus": 2, "git": {"commit": "abc1234", "dirty": False},
            "benchmarks": [outcome.as_dict()]}


def test_publish_merges_one_benchmark_and_rewrites_only_its_table(tmp_path: Path):
    published, readme = _snapshot(tmp_path)
    before = json.loads((published / readme_tables.INDEX).read_text())
    changed = readme_tables.publish(_report(tmp_path, "bench_mujoco"), published, readme)
    assert changed == ["mujoco"]
    index = json.loads((published / readme_tables.INDEX).read_text())
    assert index["bench_mujoco"]["commit"] == "abc1234"
    assert {k: v for k, v in index.items() if k != "bench_mujoco"} == \
        {k: v for k, v in before.items() if k != "bench_mujoco"}
    body = readme_tables.blocks_in(readme.read_text())["mujoco"]
    assert "2000-01-01 00:00 UTC" in body and "9.0 before" in body and "abc1234," in body
    assert readme_tables.differences(readme, published) == []


def test_publish_refuses_a_failed_run(tmp_path: Path):
    published, readme = _snapshot(tmp_path)
    with pytest.raises(ValueError):
        readme_tables.publish(_report(tmp_path, "bench_mujoco", ok=False), published, readme)
    assert readme.read_text() == README.read_text()


def test_run_all_publish_only_after_an_ok_run(tmp_path: Path, monkeypatch):
    published, readme = _snapshot(tmp_path)
    monkeypatch.setattr(readme_tables, "PUBLISHED_DIR", published)
    monkeypatch.setattr(readme_tables, "README", readme)
    ok = {"value": False}

    def fake_run_one(bench, quick, out_dir, base, timeout=None):
        report = _report(tmp_path, bench.name, ok["value"])
        return run_all.Outcome(**report["benchmarks"][0])

    monkeypatch.setattr(run_all, "run_one", fake_run_one)
    argv = ["--only", "bench_mujoco", "--out-dir", str(tmp_path / "out"), "--publish"]
    index_before = (published / readme_tables.INDEX).read_text()
    assert run_all.main(argv) == 1
    assert (published / readme_tables.INDEX).read_text() == index_before
    ok["value"] = True
    assert run_all.main(argv) == 0
    entry = json.loads((published / readme_tables.INDEX).read_text())["bench_mujoco"]
    assert entry["started_utc"] == "2000-01-01 00:00 UTC" and entry["quick"] is True
    assert readme_tables.differences(readme, published) == []


def test_readme_tables_check_cli(tmp_path: Path, capsys):
    assert readme_tables.main(["--check"]) == 0
    published, readme = _snapshot(tmp_path)
    text = readme.read_text()
    body = readme_tables.blocks_in(text)["transport"]
    readme.write_text(text.replace(body, body + " "))
    assert readme_tables.main(["--check", "--readme", str(readme),
                               "--published", str(published)]) == 1
    assert "differ" in capsys.readouterr().out
