"""The README's performance tables, rendered from the published benchmark JSON.

python -m tests.benchmarks.readme_tables [--check] [--published DIR] [--readme README.md]

tests/benchmarks/published/ holds one snapshot: <benchmark>.json as the benchmark wrote it and
index.json (per benchmark: the command, quick or normal run, when, the git commit, the load
average before and after), written by `run_all --publish`. Each table of the README lives
between `<!-- bench:NAME:start -->` and `<!-- bench:NAME:end -->` and opens with the line
saying which JSON, run, commit, date and machine load it came from. This module rewrites only
what is between the markers (the rest of the README is other people's); --check exits 1 when
the README differs from what the snapshot renders (tests/test_benchmarks_readme.py does the
same), so a hand edit of a number is caught.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
PUBLISHED_DIR = Path(__file__).resolve().parent / "published"
README = REPO / "README.md"
INDEX = "index.json"
BUSY_LOAD_PER_CPU = 0.25  # a 1-min load average above this share of the CPUs: others were busy

Docs = Mapping[str, Any]  # benchmark name -> its JSON; INDEX -> the provenance


# --------------------------------------------------------------------------- formatting
def _us(v: float | None) -> str:
    if v is None:
        return "n/a"
    if v < 10:
        return f"{v:.1f} µs"
    if v < 1000:
        return f"{v:.0f} µs"
    if v < 1_000_000:
        return f"{v / 1000:.2f} ms" if v < 10_000 else f"{v / 1000:.0f} ms"
    return f"{v / 1e6:.2f} s"


def _x(r: float | None) -> str:
    if r is None:
        return "n/a"
    return f"{r:.2f}×" if r < 10 else f"{r:.0f}×"


def _pct(v: float | None, fmt: str = ".0f") -> str:
    return "n/a" if v is None else f"{v:{fmt}} %"


def _get(doc: Any, *path: Any) -> Any:
    for key in path:
        if not isinstance(doc, Mapping | list):
            return None
        try:
            doc = doc[key]
        except (KeyError, IndexError, TypeError):
            return None
    return doc


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return (["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(r) + " |" for r in rows])


def provenance(docs: Docs, name: str) -> str:
    """Which JSON, which run, commit and date, and the machine's load around it."""
    e = _get(docs, INDEX, name) or {}
    commit = e.get("commit") or "unknown"
    if e.get("dirty"):
        commit += " with uncommitted changes"
    run = "`run_all --quick`" if e.get("quick") else "`run_all`"
    lb, la = (e.get("loadavg_before") or [None])[0], (e.get("loadavg_after") or [None])[0]
    cpus = e.get("cpus")
    load = (f"load average (1 min) {lb:.1f} before, {la:.1f} after, {cpus} CPUs"
            if lb is not None and la is not None else "load not recorded")
    busy = (lb is not None and cpus and lb > BUSY_LOAD_PER_CPU * cpus)
    shared = (": a shared machine, other jobs running beside it" if busy
              else ": the machine otherwise about idle")
    return (f"*Generated from `tests/benchmarks/published/{name}.json` "
            f"(`{e.get('command', '?')}`, {run}), commit {commit}, {e.get('started_utc', '?')}; "
            f"{load}{shared if lb is not None else ''}.*")


# --------------------------------------------------------------------------- the tables
def render_pipeline(docs: Docs) -> list[str]:
    d = docs["bench_pipeline"]
    forms = d.get("forms", {})
    comp = d.get("comparison", {})
    labels = {"jump_pipeline": "pipeline", "driver_node": "driver",
              "jump_controller": "controller", "monitor": "monitor"}

    def latency(f: dict) -> str:
        s = _get(f, "latency_us", "state_to_command") or {}
        if not s.get("n"):
            return "not measured (the probe received no command)"
        return f"{_us(s['median'])} / {_us(s['p99'])}"

    def missed(f: dict) -> str:
        c = f.get("commands", {})
        if "cycles" not in c:
            return "n/a (no two driver diagnostics in the window)"
        return f"{c['missed']:,} of {c['cycles']:,} ({100 * c['missed_fraction']:.1f} %)"

    def recorder(f: dict) -> str:
        r = f.get("recorder", {})
        rate = r.get("messages_per_s")
        if rate is None:
            return "n/a"
        if r.get("messages_per_s_source") == "bag":
            return f"{rate:,.0f} msg/s (whole bag), dropped n/a"
        return f"{rate:,.0f} msg/s, {r.get('dropped', 'n/a')}"

    def cpu(f: dict) -> str:
        c = f.get("cpu", {})
        nodes = sorted(c.get("per_node", {}).items(),
                       key=lambda kv: list(labels).index(kv[0]) if kv[0] in labels else 99)
        parts = " + ".join(f"{labels.get(n, n)} {v['percent_of_one_core']:.0f}"
                           for n, v in nodes)
        return f"{c.get('pipeline_percent_of_one_core', 0):.0f} ({parts})"

    def loop(f: dict) -> str:
        lp = f.get("loop", {})
        if not lp:
            return "n/a"
        return f"{_us(lp['lateness_p99_us_median'])} / {lp['overruns']:,}"

    def faults(f: dict) -> str:
        s = f.get("sequence", {})
        done = s.get("jump_completed") or []
        return (f"{len(s.get('faults', []))}, jump "
                f"{'done' if done and all(done) else 'not done'}")

    names = [n for n in ("composed", "processes") if n in forms]
    rows = [
        ["state → command latency, median / p99", *(latency(forms[n]) for n in names),
         f"{_x(comp.get('latency_median'))} / {_x(comp.get('latency_p99'))}"],
        ["commands that missed their cycle", *(missed(forms[n]) for n in names), "—"],
        ["recorder throughput (loop running), dropped", *(recorder(forms[n]) for n in names),
         _x(comp.get("recorder_messages_per_s"))],
        ["CPU, % of one core", *(cpu(forms[n]) for n in names), _x(comp.get("pipeline_cpu"))],
        ["driver loop lateness p99 (median of its per-second values) / overruns",
         *(loop(forms[n]) for n in names), _x(comp.get("loop_lateness_p99"))],
        ["faults in the window, the jump", *(faults(forms[n]) for n in names), "—"],
    ]
    others = ", ".join(f"{n} {_get(forms[n], 'cpu', 'others_percent_of_one_core') or 0:.0f} %"
                       for n in names)
    meta = d.get("meta", {})
    return [
        provenance(docs, "bench_pipeline"),
        f"Hold {meta.get('seconds', 0):g} s + jump, {meta.get('repeats', 1)} run(s) per form; "
        f"other programs used {others} of one core during the windows.",
        "",
        *_table(["", *names, "processes / composed"], rows),
        "",
        f"Recommended form: **{_get(d, 'recommendation', 'form')}** "
        f"({_get(d, 'recommendation', 'why')}).",
    ]


def render_transport(docs: Docs) -> list[str]:
    d = docs["bench_transport"]
    by_name = {r["name"]: r for r in d.get("results", [])}
    rows = []
    for name in (f"process/{e}/{s}" for e in ("single", "multi", "events")
                 for s in ("thread", "timer")):
        r = by_name.get(name)
        if r is None:
            continue
        lat = r.get("latency_us", {})
        _, executor, sender = name.split("/")
        rows.append([executor, sender, _us(lat.get("median")), _us(lat.get("p99")),
                     f"{r['lost']:,} of {r['sent']:,}"])
    meta = d.get("meta", {})
    return [
        provenance(docs, "bench_transport"),
        f"/evrr/motor_state at {meta.get('rate_hz', 0):g} Hz between two processes, "
        f"{meta.get('seconds', 0):g} s x {meta.get('repeats', 1)} per configuration; the "
        f"in-process configurations are in the JSON.",
        "",
        *_table(["receiver executor", "sender", "one-way latency median", "p99", "lost"], rows),
        "",
        f"Best receiver between processes (fewest lost, then p99): "
        f"`{d.get('best_receiver_between_processes')}`.",
    ]


def render_driver_loop(docs: Docs) -> list[str]:
    d = docs["bench_driver_loop"]
    dr, ba, c = d.get("driver", {}), d.get("bare", {}), d.get("comparison", {})

    def three(v: dict, key: str, stats: tuple[str, ...] = ("p50", "p99", "max")) -> str:
        return " / ".join(_us(_get(v, key, s)) for s in stats)

    def counts(v: dict) -> str:
        return f"{v.get('overruns', 0):,} / {v.get('skipped_cycles', 0):,} of {v.get('cycles', 0):,}"

    cpu_ratio = (dr["loop_thread_cpu_percent"] / ba["loop_thread_cpu_percent"]
                 if ba.get("loop_thread_cpu_percent") else None)
    t = d.get("targets", {})
    rows = [
        ["work per cycle, p50 / p99 / max", three(dr, "work_us"), three(ba, "work_us"), "—"],
        ["lateness, p50 / p99 / max", three(dr, "lateness_us"), three(ba, "lateness_us"),
         f"p99 {c.get('p99_lateness_delta_us', 0):+.0f} µs"],
        ["overruns / skipped cycles", counts(dr), counts(ba),
         _x(c.get("overrun_ratio")) if c.get("overrun_ratio") is not None else "—"],
        ["loop thread CPU, % of one core", _pct(dr.get("loop_thread_cpu_percent")),
         _pct(ba.get("loop_thread_cpu_percent"), ".1f"), _x(cpu_ratio)],
    ]

    def met(v: Any) -> str:
        return "met" if v else "not met"
    return [
        provenance(docs, "bench_driver_loop"),
        f"DriverCycle on one sim drive (rclpy publishers, a subscriber process) against the bare "
        f"loop, alternating {d.get('chunk_s', 0):g} s chunks, {d.get('seconds_per_variant', 0):g} s "
        "each.",
        "",
        *_table(["", "driver cycle", "bare loop", "driver vs bare"], rows),
        "",
        f"Targets (issues 4 and 10): lateness p99 within 100 µs of the bare loop's "
        f"{met(t.get('p99_within_100us_of_bare'))}; overruns at most 2× the bare loop's "
        f"{met(t.get('overruns_at_most_2x_bare'))}.",
    ]


def render_axes(docs: Docs) -> list[str]:
    d = docs["bench_axes"]
    bare = d.get("bare", {})
    cycles = d.get("cycles_per_variant", 0)

    def work(v: dict) -> str:
        return " / ".join(_us(_get(v, "work_us", s)) for s in ("p50", "p99", "max"))

    rows = [["bare loop", work(bare), "—", "—", _us(_get(bare, "lateness_us", "p99")),
             f"{bare.get('overruns', 0):,} / {bare.get('skipped_cycles', 0):,}"]]
    for v in d.get("variants", []):
        c = v.get("cycle_us_mean", {})
        rows.append([
            str(v["axes"]), work(v),
            _pct(_get(v, "per_axis", "cpu_percent_of_one_core"), ".1f"),
            f"{c.get('exchange', 0):.0f} + {c.get('state_publish', 0):.0f} + "
            f"{c.get('other', 0):.0f} µs",
            f"{_us(_get(v, 'lateness_us', 'p99'))} "
            f"({_x(_get(v, 'vs_bare', 'lateness_p99_ratio'))})",
            f"{v.get('overruns', 0):,} / {v.get('skipped_cycles', 0):,}",
        ])
    g = d.get("goal", {})
    goal = ("" if g.get("met") is None else
            f"Goal: {g['axes']} axes with work p99 < {g['work_p99_us_below']:g} µs: "
            f"**{'met' if g['met'] else 'not met'}** ({_us(g['work_p99_us'])}).")
    cyc = d.get("cycle", {})
    return [
        provenance(docs, "bench_axes"),
        f"Cycle `{cyc.get('form', '?')}`: {cyc.get('built', '?')}; per period "
        f"{cyc.get('per_cycle', '?')}. {cycles:,} cycles per variant at "
        f"{d.get('rate_hz', 0):g} Hz, alternating {d.get('chunk_s', 0):g} s chunks. CPU per "
        "axis: the loop thread's CPU per cycle beyond the bare loop's, at the nominal rate, "
        "divided by the axes.",
        "",
        *_table(["axes", "work per cycle, p50 / p99 / max", "CPU per axis, % of one core",
                 "per cycle (mean): every exchange() + state publish + the rest",
                 "lateness p99 (vs bare)", f"overruns / skipped (of {cycles:,} cycles)"], rows),
        "",
        goal,
    ]


def render_mujoco(docs: Docs) -> list[str]:
    d = docs["bench_mujoco"]
    engines = d.get("engines", {})
    plant_rate = _get(engines, "plant", "periods_per_cpu_s")
    rows = []
    for name, e in engines.items():
        label = "project plant" if name == "plant" else f"MuJoCo ({name})"
        rate = e.get("periods_per_cpu_s")
        rows.append([label, f"{e.get('integrator', '?')}, {e.get('substeps_per_period', '?')}",
                     f"{rate:,.0f}", f"{e.get('real_time_factor_cpu', 0):.2f}",
                     _us(1e6 / rate if rate else None),
                     "1" if name == "plant" else _x(plant_rate / rate if rate else None)])
    bare = d.get("bare_mj_step", {})
    return [
        provenance(docs, "bench_mujoco"),
        f"{d.get('work', '')}; rates per CPU second.",
        "",
        *_table(["engine", "integrator, substeps per 1 ms period", "periods per CPU-s",
                 "real-time factor (CPU)", "CPU per period", "plant faster by"], rows),
        "",
        f"Bare `mj_step` of the same model without the plant's callback: "
        f"{bare.get('steps_per_cpu_s', 0):,.0f} steps per CPU-s ({bare.get('integrator', '?')}).",
    ]


def render_monitor(docs: Docs) -> list[str]:
    d = docs["bench_monitor"]
    rows = []
    for r in d.get("rates", []):
        cpu = r.get("cpu_percent_of_one_core", {})
        ms = r.get("motor_states", {})
        lag = _get(r, "lag_behind_motor_state_us", "knee_state") or {}
        rows.append([
            f"{r.get('rate', 0):g}× ({r.get('target_motor_state_hz', 0):,.0f} Hz asked, "
            f"{r.get('achieved_motor_state_hz') or 0:,.0f} Hz published)",
            _pct(cpu.get("monitor"), ".1f"), _pct(cpu.get("baseline_bare_subscriber"), ".1f"),
            _x(cpu.get("ratio")),
            f"{ms.get('recorded_in_bag', 0):,} of {ms.get('replayed', 0):,} "
            f"(lost {ms.get('lost', 'n/a')})",
            f"{_us(lag.get('p50'))} / {_us(lag.get('p99'))}",
        ])
    t, m = d.get("targets", {}), d.get("met", {})

    def met(key: str) -> str:
        v = m.get(key)
        return "not measured" if v is None else ("**met**" if v else "**not met**")

    return [
        provenance(docs, "bench_monitor"),
        f"{d.get('description', '')}. Source: a lockstep jump of "
        f"{_get(d, 'source', 'sim_seconds') or 0:g} s.",
        "",
        *_table(["replay rate", "monitor CPU, % of one core", "bare subscriber (baseline)",
                 "monitor vs bare", "motor states recorded", "knee_state lag p50 / p99"], rows),
        "",
        f"Targets (issue 10): ≤ {t.get('cpu_percent_of_one_core_at_1x_max', 25):g} % of one core "
        f"at 1 kHz {met('cpu_percent_of_one_core_at_1x_max')}; nothing lost at 5× "
        f"{met('motor_states_lost_at_5x')}; knee_state lag p99 ≤ "
        f"{t.get('knee_state_lag_p99_ms_at_1x_max', 5):g} ms at 1 kHz "
        f"{met('knee_state_lag_p99_ms_at_1x_max')}.",
    ]


Renderer = Callable[[Docs], list[str]]
# block name -> (the benchmark JSON it reads, renderer)
BLOCKS: dict[str, tuple[str, Renderer]] = {
    "pipeline": ("bench_pipeline", render_pipeline),
    "transport": ("bench_transport", render_transport),
    "driver_loop": ("bench_driver_loop", render_driver_loop),
    "axes": ("bench_axes", render_axes),
    "mujoco": ("bench_mujoco", render_mujoco),
    "monitor": ("bench_monitor", render_monitor),
}


# --------------------------------------------------------------------------- the README
def markers(name: str) -> tuple[str, str]:
    return f"<!-- bench:{name}:start -->", f"<!-- bench:{name}:end -->"


def load_docs(published: Path) -> dict[str, Any]:
    docs: dict[str, Any] = {INDEX: json.loads((published / INDEX).read_text())}
    for bench, _ in BLOCKS.values():
        docs[bench] = json.loads((published / f"{bench}.json").read_text())
    return docs


def render_all(published: Path) -> dict[str, str]:
    docs = load_docs(published)
    return {name: "\n".join(fn(docs)).rstrip("\n") for name, (_, fn) in BLOCKS.items()}


def blocks_in(text: str) -> dict[str, str]:
    """What the README holds between each pair of markers."""
    found = {}
    for m in re.finditer(r"<!-- bench:([\w-]+):start -->\n(.*?)\n<!-- bench:\1:end -->", text,
                         re.DOTALL):
        found[m.group(1)] = m.group(2)
    return found


def replace_blocks(text: str, blocks: Mapping[str, str]) -> str:
    for name, body in blocks.items():
        start, end = markers(name)
        if text.count(start) != 1 or text.count(end) != 1 or text.index(start) > text.index(end):
            raise ValueError(f"README: expected one {start} ... {end} pair")
        head, rest = text.split(start, 1)
        _, tail = rest.split(end, 1)
        text = f"{head}{start}\n{body}\n{end}{tail}"
    return text


def write_readme(readme: Path, published: Path) -> list[str]:
    """Rewrite the blocks; the names of those that changed. Read, replace and write at once:
    other sections of the README may be edited by others meanwhile."""
    blocks = render_all(published)
    text = readme.read_text()
    old = blocks_in(text)
    new = replace_blocks(text, blocks)
    if new != text:
        readme.write_text(new)
    return [n for n, body in blocks.items() if old.get(n) != body]


def differences(readme: Path, published: Path) -> list[str]:
    """Blocks whose README text is not what the snapshot renders (or that are missing)."""
    found = blocks_in(readme.read_text())
    return [n for n, body in render_all(published).items() if found.get(n) != body]


def index_entry(outcome: Mapping[str, Any], report: Mapping[str, Any]) -> dict[str, Any]:
    git = report.get("git") or {}
    return {"json": f"{outcome['name']}.json", "command": outcome.get("command", ""),
            "quick": bool(outcome.get("quick", report.get("quick"))),
            "started_utc": outcome.get("started_utc", ""), "seconds": outcome.get("seconds"),
            "loadavg_before": outcome.get("loadavg_before"),
            "loadavg_after": outcome.get("loadavg_after"), "cpus": report.get("cpus"),
            "commit": git.get("commit"), "dirty": git.get("dirty"),
            "summary": outcome.get("summary", "")}


def publish(report: Mapping[str, Any], published: Path, readme: Path) -> list[str] | None:
    """Copy an ok run's benchmark JSON into the snapshot (merging index.json: a benchmark not in
    this run keeps its earlier entry), then rewrite the README's blocks: the changed blocks, or
    None when some table's benchmark was never published (the README is left alone)."""
    if not report.get("ok"):
        raise ValueError("only a run where every benchmark was ok is published")
    published.mkdir(parents=True, exist_ok=True)
    index_path = published / INDEX
    index = json.loads(index_path.read_text()) if index_path.is_file() else {}
    for outcome in report["benchmarks"]:
        shutil.copyfile(outcome["json_path"], published / f"{outcome['name']}.json")
        index[outcome["name"]] = index_entry(outcome, report)
    index_path.write_text(json.dumps(dict(sorted(index.items())), indent=2) + "\n")
    missing = [b for b, _ in BLOCKS.values() if not (published / f"{b}.json").is_file()]
    if missing:  # the README cannot be rendered until every table's benchmark is published
        print(f"README not rewritten: not yet published: {', '.join(missing)}", file=sys.stderr)
        return None
    return write_readme(readme, published)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true",
                   help="exit 1 when the README's tables differ from the snapshot's")
    p.add_argument("--published", type=Path, default=PUBLISHED_DIR)
    p.add_argument("--readme", type=Path, default=README)
    args = p.parse_args(argv)
    if args.check:
        diff = differences(args.readme, args.published)
        if diff:
            print(f"README tables differ from {args.published}: {', '.join(diff)} "
                  "(python -m tests.benchmarks.readme_tables rewrites them)")
            return 1
        print("README tables match the published snapshot")
        return 0
    changed = write_readme(args.readme, args.published)
    print(f"rewritten: {', '.join(changed)}" if changed else "README tables unchanged")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
