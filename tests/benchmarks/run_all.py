"""Run every benchmark as its own process and collect their JSON.

python -m tests.benchmarks.run_all [--quick] [--out-dir results] [--only NAME[,NAME...]]
    [--domain-base N] [--timeout S] [--publish]

(`ros2_ws/evrr bench [args]` runs this.) Benchmarks, in this order, each `python -m
tests.benchmarks.<name> ... --out <out-dir>/<name>.json` with modest default durations, or the
shortest that still exercises everything with --quick:

  bench_transport    1 kHz one-way latency/loss per executor      3 s x 2 repeats | 0.5 s x 1
  bench_design       batch vs scalar take-off model, full study   full-scale study | a coarse
                                                                  copy of it, 20 reference designs
  bench_driver_loop  driver cycle vs bare loop (if the module     10 s | 2 s
                     exists)
  bench_pipeline     whole pipeline, composed vs processes        10 s hold + jump | 1 s + jump
  bench_axes         1, 4, 14 sim axes in one 1 kHz cycle vs      10 s per variant | 0.5 s
                     bare loop
  bench_mujoco       MuJoCo platform vs the project's plant       3 bursts, best of 3, 5 and
                     (no ROS)                                     10 substeps | 1 burst, 5
  bench_monitor      monitor + recorder fed a recorded jump by    12 s source at 1x, 5x | 4 s
                     replay, vs a bare subscriber                 source at 1x
  bench_ethercat     exchange and lateness per 1 kHz cycle,       5 s per variant | 0.5 s
                     ethercat vs canopen vs sim, 1 and 14 axes
                     (emulated slaves; ethercat needs root)

Each gets its own ROS_DOMAIN_ID (--domain-base + a fixed offset, default base
$EVRR_BENCH_DOMAIN_ID or 180) and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST. Output of each
goes to <out-dir>/logs/<name>.log; a one-line summary per benchmark is printed and
<out-dir>/run_all.json lists them (ok, exit code, seconds, JSON path, summary, the command,
start time, load average before/after, git commit). Exit status: 0 if every benchmark exited 0
and wrote valid JSON, 1 otherwise, 2 for bad arguments.

--publish (only when every benchmark run was ok): copy their JSON to
tests/benchmarks/published/ (index.json there: which run, commit, date and load each came
from; a benchmark not run keeps its earlier snapshot) and rewrite the README's generated
performance tables from that snapshot (tests/benchmarks/readme_tables.py; a test checks the
README against it).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[2]
BENCH_DIR = Path(__file__).resolve().parent
DEFAULT_DOMAIN_BASE = 180
DOMAIN_ID_MAX = 232
QUICK_STUDY_NAME = "bench_design_quick_study.yaml"


def _get(doc: Any, *path: Any, default: Any = None) -> Any:
    for key in path:
        try:
            doc = doc[key]
        except (KeyError, IndexError, TypeError):
            return default
    return doc


def _f(value: Any, fmt: str = ".0f") -> str:
    return "n/a" if not isinstance(value, int | float) else format(value, fmt)


# --------------------------------------------------------------------------- one-line summaries
def summary_transport(doc: dict) -> str:
    best = _get(doc, "best_receiver_between_processes")
    row = next((r for r in _get(doc, "results", default=[]) if r.get("name") == best), {})
    return (f"best between processes {best}: median {_f(_get(row, 'latency_us', 'median'))} us, "
            f"p99 {_f(_get(row, 'latency_us', 'p99'))} us, lost {row.get('lost', 'n/a')}")


def summary_design(doc: dict) -> str:
    b = _get(doc, "throughput", "batch_float32", default={})
    return (f"batch float32 {_f(b.get('designs_per_cpu_s'))} designs/CPU-s, "
            f"ratio {_f(b.get('ratio_cpu'), '.1f')}x vs scalar; full study "
            f"{_f(_get(doc, 'full_study', 'wall_s'), '.1f')} s")


def summary_driver_loop(doc: dict) -> str:
    return (f"lateness p99 driver {_f(_get(doc, 'driver', 'lateness_us', 'p99'), '.1f')} us vs "
            f"bare {_f(_get(doc, 'bare', 'lateness_us', 'p99'), '.1f')} us (delta "
            f"{_f(_get(doc, 'comparison', 'p99_lateness_delta_us'), '+.1f')} us), overruns "
            f"{_get(doc, 'driver', 'overruns', default='n/a')} vs "
            f"{_get(doc, 'bare', 'overruns', default='n/a')}")


def summary_axes(doc: dict) -> str:
    parts = [f"N={_get(v, 'axes')} work p50/p99 {_f(_get(v, 'work_us', 'p50'))}/"
             f"{_f(_get(v, 'work_us', 'p99'))} us, CPU/axis "
             f"{_f(_get(v, 'per_axis', 'cpu_percent_of_one_core'), '.1f')} %"
             for v in _get(doc, "variants", default=[])]
    goal = _get(doc, "goal", default={})
    met = goal.get("met")
    return ("; ".join(parts) + f" (bare p99 {_f(_get(doc, 'bare', 'work_us', 'p99'), '.1f')} us)"
            + ("" if met is None else f"; goal N={goal.get('axes')} p99 < "
               f"{_f(goal.get('work_p99_us_below'))} us {'met' if met else 'not met'}"))


def summary_monitor(doc: dict) -> str:
    parts = [f"{_f(r.get('rate'), 'g')}x ({_f(r.get('achieved_motor_state_hz'))} Hz): monitor "
             f"{_f(_get(r, 'cpu_percent_of_one_core', 'monitor'), '.1f')} % vs bare "
             f"{_f(_get(r, 'cpu_percent_of_one_core', 'baseline_bare_subscriber'), '.1f')} %, "
             f"lost {_get(r, 'motor_states', 'lost', default='n/a')}, lag p99 "
             f"{_f(_get(r, 'lag_behind_motor_state_us', 'knee_state', 'p99'))} us"
             for r in _get(doc, "rates", default=[])]
    return "; ".join(parts)


def summary_mujoco(doc: dict) -> str:
    default = _get(doc, "comparison", "default_mujoco", default="mujoco_5")
    plant, mj = _get(doc, "engines", "plant", default={}), _get(doc, "engines", default, default={})
    return (f"plant {_f(plant.get('periods_per_cpu_s'))} periods/CPU-s (real-time x"
            f"{_f(plant.get('real_time_factor_cpu'), '.2f')}), {default} "
            f"{_f(mj.get('periods_per_cpu_s'))} (x{_f(mj.get('real_time_factor_cpu'), '.2f')})")


def summary_pipeline(doc: dict) -> str:
    parts = []
    for form in ("composed", "processes"):
        f = _get(doc, "forms", form)
        if f is None:
            continue
        lat = _get(f, "latency_us", "state_to_command", default={})
        missed = _get(f, "commands", "missed_fraction")
        parts.append(f"{form} median {_f(lat.get('median'))} / p99 {_f(lat.get('p99'))} us, "
                     f"missed {_f(100 * missed if missed is not None else None, '.2f')} %")
    return "; ".join(parts) + f" -> {_get(doc, 'recommendation', 'form')}"


def summary_ethercat(doc: dict) -> str:
    parts = []
    for r in _get(doc, "results", default=[]):
        if r.get("ok"):
            parts.append(f"{r.get('backend')} x{r.get('axes')}: exchange p99 "
                         f"{_f(_get(r, 'exchange_us', 'p99'))} us, lateness p99 "
                         f"{_f(_get(r, 'lateness_us', 'p99'))} us")
        else:
            parts.append(f"{r.get('backend')} x{r.get('axes')}: not run")
    return "; ".join(parts)


# --------------------------------------------------------------------------- the benchmarks
@dataclass(frozen=True)
class Benchmark:
    name: str
    normal: tuple[str, ...]
    quick: tuple[str, ...]
    domain_offset: int | None  # None: no ROS
    summary: Callable[[dict], str]
    timeout_s: float = 1800.0

    @property
    def module(self) -> str:
        return f"tests.benchmarks.{self.name}"

    def available(self) -> bool:
        return (BENCH_DIR / f"{self.name}.py").is_file()


BENCHMARKS: tuple[Benchmark, ...] = (
    Benchmark("bench_transport", ("--seconds", "3", "--repeats", "2"),
              ("--seconds", "0.5", "--repeats", "1"), 2, summary_transport),
    Benchmark("bench_design", (), ("--reference-designs", "20", "--repeat", "1"), None,
              summary_design),
    Benchmark("bench_driver_loop", ("--seconds", "10"), ("--seconds", "2", "--chunk-s", "1"), 3,
              summary_driver_loop),
    Benchmark("bench_pipeline", ("--seconds", "10"), ("--seconds", "1"), 0, summary_pipeline),
    Benchmark("bench_axes", ("--seconds", "10"), ("--seconds", "0.5", "--chunk-s", "0.5"), 1,
              summary_axes),
    Benchmark("bench_mujoco", (), ("--bursts", "1", "--repeat", "1", "--substeps", "5"), None,
              summary_mujoco),
    Benchmark("bench_monitor", (), ("--quick", "--rates", "1"), 6, summary_monitor),
    Benchmark("bench_ethercat", ("--seconds", "5"), ("--seconds", "0.5"), None,
              summary_ethercat),
)
BY_NAME = {b.name: b for b in BENCHMARKS}


def write_quick_study(out_dir: Path) -> Path:
    """A coarse copy of the full-scale design study (a few hundred designs): --quick only."""
    study = yaml.safe_load((REPO / "config" / "design_study_fullscale.yaml").read_text())
    study["name"] = "quick"
    study["evrr"]["r_mm"]["step"] = 10.0
    study["evrr"]["S0_mm"]["step"] = 50.0
    study["evrr"]["delta_theta_deg"]["step"] = 3.0
    study["frr"]["k"]["step"] = 5
    study["refine"]["max_evaluations"] = 20
    path = out_dir / "logs" / QUICK_STUDY_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    return path


@dataclass
class Outcome:
    name: str
    ok: bool
    returncode: int | None
    seconds: float
    json_path: str
    log_path: str
    summary: str
    # where the numbers came from (the README's tables say it): the benchmark's own arguments,
    # when it ran and the machine's load around it
    command: str = ""
    quick: bool = False
    started_utc: str = ""
    loadavg_before: list[float] = field(default_factory=list)
    loadavg_after: list[float] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def command_for(bench: Benchmark, quick: bool, out_json: Path, domain_base: int,
                out_dir: Path) -> list[str]:
    args = list(bench.quick if quick else bench.normal)
    if bench.name == "bench_design" and quick:
        args += ["--study", str(write_quick_study(out_dir))]
    if bench.domain_offset is not None:
        args += ["--domain", str(domain_base + bench.domain_offset)]
    return [sys.executable, "-m", bench.module, *args, "--out", str(out_json)]


def environment(bench: Benchmark, domain_base: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    if bench.domain_offset is not None:
        env["ROS_DOMAIN_ID"] = str(domain_base + bench.domain_offset)
        env["EVRR_BENCH_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    return env


def run_one(bench: Benchmark, quick: bool, out_dir: Path, domain_base: int,
            timeout_s: float | None = None, argv: list[str] | None = None) -> Outcome:
    """Run one benchmark process (argv overrides the command, for tests) and judge it."""
    out_json = out_dir / f"{bench.name}.json"
    log = out_dir / "logs" / f"{bench.name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(FileNotFoundError):
        out_json.unlink()  # a stale file must not pass for this run's result
    cmd = argv or command_for(bench, quick, out_json, domain_base, out_dir)
    timeout = timeout_s or bench.timeout_s
    started_utc = utc_now()
    load_before = list(os.getloadavg())
    start = time.monotonic()
    with open(log, "wb") as out:
        out.write((" ".join(cmd) + "\n").encode())
        out.flush()
        proc = subprocess.Popen(cmd, cwd=REPO, env=environment(bench, domain_base), stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)
        try:
            code: int | None = proc.wait(timeout=timeout)
            note = ""
        except BaseException as exc:  # timeout, or Ctrl-C here: stop it and its children
            _stop_group(proc)
            code = proc.returncode
            if not isinstance(exc, subprocess.TimeoutExpired):
                raise
            note = f"timed out after {timeout:g} s"
    seconds = time.monotonic() - start
    doc, problem = None, note
    if not problem:
        try:
            doc = json.loads(out_json.read_text())
        except FileNotFoundError:
            problem = f"no JSON written ({out_json})"
        except json.JSONDecodeError as exc:
            problem = f"invalid JSON in {out_json}: {exc}"
    ok = code == 0 and doc is not None
    if doc is not None:
        try:
            summary = bench.summary(doc)
        except Exception as exc:  # a summary must never hide the run's own result
            summary = f"wrote {out_json.name} (summary failed: {exc})"
    else:
        summary = ""
    if not ok:
        tail = _log_tail(log)
        summary = (f"FAILED (exit {code}{'; ' + problem if problem else ''}); see {log}"
                   + (f": {tail}" if tail else "") + (f"; {summary}" if summary else ""))
    return Outcome(bench.name, ok, code, seconds, str(out_json), str(log), summary,
                   command=shown_command(cmd), quick=quick, started_utc=started_utc,
                   loadavg_before=load_before, loadavg_after=list(os.getloadavg()))


def utc_now() -> str:
    return datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")


def shown_command(cmd: Sequence[str]) -> str:
    """The benchmark's command as a reader would type it: no interpreter path, no --out or
    --domain (where this run put its file and which domain it took), and a generated quick
    study named by its role."""
    args = list(cmd[1:]) if cmd and cmd[0] == sys.executable else list(cmd)
    shown: list[str] = ["python"] if cmd and cmd[0] == sys.executable else []
    skip = False
    for i, a in enumerate(args):
        if skip:
            skip = False
            continue
        if a in ("--out", "--domain"):
            skip = True
            continue
        if i and args[i - 1] == "--study" and a.endswith(QUICK_STUDY_NAME):
            a = "<a coarse copy of config/design_study_fullscale.yaml>"
        shown.append(a)
    return " ".join(shown)


def _shown_path(path: Path) -> str:
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def git_state() -> dict[str, Any]:
    """HEAD's short hash and whether the work tree differs from it (others' edits included)."""
    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True,
                                  timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "--short", "HEAD")
    status = git("status", "--porcelain")
    return {"commit": commit, "dirty": bool(status) if status is not None else None}


def _stop_group(proc: subprocess.Popen) -> None:
    """SIGINT, then SIGTERM, then SIGKILL to the benchmark's own process group."""
    for sig, wait in ((signal.SIGINT, 10.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=wait)
            break
        except subprocess.TimeoutExpired:
            continue
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)  # anything the benchmark left in its group


def _log_tail(log: Path) -> str:
    try:
        lines = [x for x in log.read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        return ""
    return lines[-1][:300] if lines else ""


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="shortest runs of every benchmark")
    p.add_argument("--out-dir", type=Path, default=Path("results"))
    p.add_argument("--only", default="", help="comma-separated benchmark names "
                   f"({', '.join(BY_NAME)}); default: all")
    p.add_argument("--domain-base", type=int,
                   default=int(os.environ.get("EVRR_BENCH_DOMAIN_ID", DEFAULT_DOMAIN_BASE)),
                   help="ROS_DOMAIN_ID of the first benchmark; the others use base+1..base+3")
    p.add_argument("--timeout", type=float, default=None,
                   help="seconds per benchmark before it is stopped (default 1800)")
    p.add_argument("--publish", action="store_true",
                   help="after a run where every benchmark was ok: copy their JSON to "
                        "tests/benchmarks/published/ and rewrite the README's tables")
    args = p.parse_args(argv)
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        p.error(f"--only: unknown benchmark(s) {', '.join(unknown)}; allowed: "
                f"{', '.join(BY_NAME)}")
    args.selected = [BY_NAME[n] for n in names] if names else list(BENCHMARKS)
    top = args.domain_base + max(b.domain_offset or 0 for b in BENCHMARKS)
    if args.domain_base < 0 or top > DOMAIN_ID_MAX:
        p.error(f"--domain-base {args.domain_base}: allowed 0..{DOMAIN_ID_MAX - 3} "
                "(the benchmarks use base..base+3)")
    if args.timeout is not None and args.timeout <= 0:
        p.error(f"--timeout {args.timeout}: must be > 0")
    return args


def _on_sigterm(signum, _frame) -> None:
    raise KeyboardInterrupt(f"signal {signum}")  # run_one stops the running benchmark's group


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    signal.signal(signal.SIGTERM, _on_sigterm)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    outcomes: list[Outcome] = []
    skipped: list[str] = []
    started = time.monotonic()
    load_before = os.getloadavg()
    for bench in args.selected:
        if not bench.available():
            skipped.append(bench.name)
            print(f"{bench.name:<18} skipped (tests/benchmarks/{bench.name}.py not present)",
                  flush=True)
            continue
        print(f"{bench.name:<18} running{' (quick)' if args.quick else ''} ...", flush=True)
        outcome = run_one(bench, args.quick, args.out_dir, args.domain_base, args.timeout)
        outcomes.append(outcome)
        print(f"{bench.name:<18} {'ok' if outcome.ok else 'FAILED'} in {outcome.seconds:.0f} s: "
              f"{outcome.summary}", flush=True)
    report = {
        "benchmark": "run_all", "quick": args.quick, "wall_s": time.monotonic() - started,
        "loadavg_before": load_before, "loadavg_after": os.getloadavg(),
        "cpus": os.cpu_count(), "domain_base": args.domain_base, "git": git_state(),
        "ok": all(o.ok for o in outcomes) and bool(outcomes),
        "benchmarks": [o.as_dict() for o in outcomes], "skipped": skipped,
    }
    (args.out_dir / "run_all.json").write_text(json.dumps(report, indent=2) + "\n")
    failed = [o.name for o in outcomes if not o.ok]
    print(f"{len(outcomes) - len(failed)}/{len(outcomes)} benchmarks ok"
          + (f"; failed: {', '.join(failed)}" if failed else "")
          + f"; results in {args.out_dir}/", flush=True)
    if not report["ok"]:
        if args.publish:
            print("not published: every benchmark of the run must be ok", flush=True)
        return 1
    if args.publish:
        from tests.benchmarks import readme_tables

        changed = readme_tables.publish(report, readme_tables.PUBLISHED_DIR,
                                        readme_tables.README)
        tables = ("not rewritten (see above)" if changed is None
                  else f"rewritten: {', '.join(changed)}" if changed else "unchanged")
        print(f"published {', '.join(o.name for o in outcomes)} to "
              f"{_shown_path(readme_tables.PUBLISHED_DIR)}/; README tables {tables}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
