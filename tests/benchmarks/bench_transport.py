"""Transport benchmark: one-way latency and loss of /evrr/motor_state at 1 kHz.

python -m tests.benchmarks.bench_transport [--out results/bench_transport.json]
    [--seconds 3] [--rate 1000] [--domain N]

Configurations, all in one run (so ratios compare like with like on a shared machine):
- process: sender and receiver in two processes; receiver spun by SingleThreadedExecutor,
  MultiThreadedExecutor or rclpy.experimental.EventsExecutor; sender publishing from an rclpy
  timer (SingleThreadedExecutor) or from a plain thread with absolute deadlines;
- inproc: both nodes in one process (one context, so one DDS participant), one executor of the
  three kinds spinning both, sender = timer or thread.
Latency = receive time - send time, both CLOCK_MONOTONIC (system-wide, so comparable across
processes), the send time carried in header.stamp. Loss = sent - received, with the contract
QoS of the topic (reliable, keep last 100). Ratios are against the baseline configuration
'process/single/thread'. Every process gets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the
benchmark's own ROS_DOMAIN_ID (--domain, default $EVRR_BENCH_DOMAIN_ID or 99).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import subprocess
import sys
import threading
import time
from pathlib import Path

from tests.benchmarks.cli_types import domain_id, int_range, positive_float, positive_int

EXECUTOR_KINDS = ("single", "multi", "events")
SENDERS = ("timer", "thread")
BASELINE = "process/single/thread"


# --------------------------------------------------------------------------- ROS side roles
def _ros():
    """Import rclpy only in the roles (the orchestrator starts processes, no ROS itself)."""
    import rclpy
    from evrr_msgs_py.runtime import make_executor
    from evrr_msgs_py.stamps import ns_from_time, time_from_ns
    from rclpy.signals import SignalHandlerOptions

    from evrr_msgs_py import MotorState, topics

    return rclpy, SignalHandlerOptions, MotorState, topics, make_executor, ns_from_time, time_from_ns


class Receiver:
    def __init__(self, node, count: int) -> None:
        _, _, _, topics, _, ns_from_time, _ = _ros()
        self._ns_from_time = ns_from_time
        self.count = count
        self.latencies_ns: list[int] = []
        self.sequence: list[int] = []
        self.done = threading.Event()
        self.last_rx = 0.0
        spec = topics.MOTOR_STATE
        self.sub = node.create_subscription(spec.msg_type, spec.name, self._on_msg, spec.qos)

    def _on_msg(self, msg) -> None:
        now = time.monotonic_ns()
        self.last_rx = now / 1e9
        self.latencies_ns.append(now - self._ns_from_time(msg.header.stamp))
        self.sequence.append(int(msg.position[0]))
        if len(self.latencies_ns) >= self.count:
            self.done.set()

    def idle(self, seconds: float = 1.0) -> bool:
        """Messages came, then none for `seconds`: the rest was lost."""
        return bool(self.last_rx) and time.monotonic() - self.last_rx > seconds


class Sender:
    def __init__(self, node, count: int, rate: float) -> None:
        _, _, MotorState, topics, _, _, time_from_ns = _ros()
        self._make = lambda n: MotorState(0, float(n), 0.0, 0.0).to_msg()
        self._time_from_ns = time_from_ns
        spec = topics.MOTOR_STATE
        self.pub = node.create_publisher(spec.msg_type, spec.name, spec.qos)
        self.node, self.count, self.period_ns = node, count, int(1e9 / rate)
        self.sent = 0
        self.send_times_ns: list[int] = []
        self.done = threading.Event()

    def send_one(self) -> None:
        if self.sent >= self.count:
            self.done.set()
            return
        msg = self._make(self.sent)
        now = time.monotonic_ns()
        msg.header.stamp = self._time_from_ns(now)
        self.pub.publish(msg)
        self.send_times_ns.append(now)
        self.sent += 1
        if self.sent >= self.count:
            self.done.set()

    def start_timer(self) -> None:
        self.timer = self.node.create_timer(self.period_ns / 1e9, self.send_one)

    def run_thread(self) -> None:
        start = time.monotonic_ns()
        for n in range(self.count):
            wait = start + n * self.period_ns - time.monotonic_ns()
            if wait > 0:
                time.sleep(wait / 1e9)
            self.send_one()

    def wait_matched(self, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while self.pub.get_subscription_count() < 1:
            if time.monotonic() > deadline:
                raise RuntimeError("no subscriber matched")
            time.sleep(0.01)


def _spin_until(executor, event: threading.Event, timeout: float, idle=lambda: False) -> None:
    deadline = time.monotonic() + timeout
    while not event.is_set() and time.monotonic() < deadline and not idle():
        executor.spin_once(timeout_sec=0.01)


def role_recv(args) -> int:
    rclpy, SHO, _, _, make_executor, _, _ = _ros()
    rclpy.init(signal_handler_options=SHO.NO)
    node = rclpy.create_node("bench_receiver")
    rx = Receiver(node, args.count)
    executor = make_executor(args.executor)
    executor.add_node(node)
    print("READY", flush=True)
    try:
        _spin_until(executor, rx.done, args.timeout, rx.idle)
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    Path(args.out).write_text(json.dumps({"latencies_ns": rx.latencies_ns, "sequence": rx.sequence}))
    return 0


def role_send(args) -> int:
    rclpy, SHO, _, _, make_executor, _, _ = _ros()
    from rclpy.duration import Duration

    rclpy.init(signal_handler_options=SHO.NO)
    node = rclpy.create_node("bench_sender")
    tx = Sender(node, args.count, args.rate)
    executor = make_executor("single")
    executor.add_node(node)
    try:
        tx.wait_matched()
        if args.sender == "timer":
            tx.start_timer()
            _spin_until(executor, tx.done, args.timeout)
        else:
            tx.run_thread()
        tx.pub.wait_for_all_acked(Duration(seconds=10.0))
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    Path(args.out).write_text(json.dumps({"send_times_ns": tx.send_times_ns}))
    return 0


def role_inproc(args) -> int:
    rclpy, SHO, _, _, make_executor, _, _ = _ros()
    rclpy.init(signal_handler_options=SHO.NO)
    rx_node, tx_node = rclpy.create_node("bench_receiver"), rclpy.create_node("bench_sender")
    rx = Receiver(rx_node, args.count)
    tx = Sender(tx_node, args.count, args.rate)
    executor = make_executor(args.executor)
    executor.add_node(rx_node)
    executor.add_node(tx_node)
    try:
        tx.wait_matched()
        time.sleep(0.2)  # the subscription side of the match settles too
        if args.sender == "timer":
            tx.start_timer()
            _spin_until(executor, rx.done, args.timeout, rx.idle)
        else:
            spinner = threading.Thread(target=_spin_until,
                                       args=(executor, rx.done, args.timeout, rx.idle))
            spinner.start()
            tx.run_thread()
            spinner.join()
    finally:
        executor.shutdown(timeout_sec=1.0)
        rx_node.destroy_node()
        tx_node.destroy_node()
        rclpy.try_shutdown()
    Path(args.out).write_text(json.dumps({"latencies_ns": rx.latencies_ns, "sequence": rx.sequence,
                                          "send_times_ns": tx.send_times_ns}))
    return 0


# --------------------------------------------------------------------------- orchestration
def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    env.pop("ROS_STATIC_PEERS", None)
    return env


def _role(role: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "tests.benchmarks.bench_transport", "--role", role, *args]


def _percentiles(values_ns: list[int]) -> dict[str, float]:
    import numpy as np

    if not values_ns:
        return {}
    us = np.asarray(values_ns, dtype=float) / 1e3
    return {"median": float(np.median(us)), "p90": float(np.percentile(us, 90)),
            "p99": float(np.percentile(us, 99)), "max": float(us.max()), "mean": float(us.mean())}


def _summarise(name: str, rate: float, runs: list[tuple[dict, list[int]]]) -> dict:
    """Pool the repeats of one configuration: (receiver data, send times) per repeat."""
    latencies, jitter, per_run = [], [], []
    sent = received = lost = duplicates = reordered = 0
    for recv, send_times in runs:
        seq = recv["sequence"]
        sent += len(send_times)
        received += len(seq)
        lost += len(send_times) - len(set(seq))
        duplicates += len(seq) - len(set(seq))
        reordered += sum(1 for a, b in itertools.pairwise(seq) if b < a)
        latencies += recv["latencies_ns"]
        jitter += [int(abs(b - a - 1e9 / rate)) for a, b in itertools.pairwise(send_times)]
        per_run.append({k: round(v, 1) for k, v in _percentiles(recv["latencies_ns"]).items()
                        if k in ("median", "p99")})
    return {
        "name": name, "sent": sent, "received": received, "lost": lost,
        "duplicates": duplicates, "reordered": reordered,
        "latency_us": _percentiles(latencies), "latency_us_per_repeat": per_run,
        "send_period_error_us": _percentiles(jitter),
    }


def run_config(mode: str, executor: str, sender: str, args, work: Path) -> tuple[dict, list[int]]:
    """One run of one configuration: (receiver data, send times)."""
    tag = f"{mode}_{executor}_{sender}_{time.monotonic_ns()}"
    common = ["--count", str(args.count), "--rate", str(args.rate), "--timeout",
              str(args.seconds + 20)]
    env = _env(args.domain)
    rx_out, tx_out = work / f"{tag}_rx.json", work / f"{tag}_tx.json"
    if mode == "inproc":
        subprocess.run(_role("inproc", "--executor", executor, "--sender", sender, "--out",
                             str(rx_out), *common), env=env, check=True, timeout=args.seconds + 60)
        data = json.loads(rx_out.read_text())
        return data, data["send_times_ns"]
    recv = subprocess.Popen(_role("recv", "--executor", executor, "--out", str(rx_out), *common),
                            env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert recv.stdout.readline().strip() == "READY"
        subprocess.run(_role("send", "--sender", sender, "--out", str(tx_out), *common), env=env,
                       check=True, timeout=args.seconds + 60)
        recv.wait(timeout=args.seconds + 60)
    finally:
        if recv.poll() is None:
            recv.kill()
    return json.loads(rx_out.read_text()), json.loads(tx_out.read_text())["send_times_ns"]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/bench_transport.json")
    parser.add_argument("--seconds", type=positive_float(3600.0), default=3.0)
    parser.add_argument("--rate", type=positive_float(100_000.0), default=1000.0, help="Hz")
    parser.add_argument("--repeats", type=positive_int(100), default=2,
                        help="interleaved runs per configuration")
    parser.add_argument("--domain", type=domain_id(),
                        default=int(os.environ.get("EVRR_BENCH_DOMAIN_ID", "99")))
    parser.add_argument("--role", choices=("recv", "send", "inproc"), help=argparse.SUPPRESS)
    parser.add_argument("--executor", choices=EXECUTOR_KINDS, default="single",
                        help=argparse.SUPPRESS)
    parser.add_argument("--sender", choices=SENDERS, default="thread", help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int_range(0), default=0, help=argparse.SUPPRESS)
    parser.add_argument("--timeout", type=positive_float(), default=60.0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if not args.role:
        args.count = int(args.seconds * args.rate)
        if args.count < 1:
            parser.error(f"--seconds {args.seconds:g} x --rate {args.rate:g}: allowed a "
                         "product >= 1 (at least one message)")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.role:
        return {"recv": role_recv, "send": role_send, "inproc": role_inproc}[args.role](args)

    import tempfile

    import rclpy

    configs = [(m, e, x) for m in ("process", "inproc") for e in EXECUTOR_KINDS for x in SENDERS]
    runs: dict[str, list] = {f"{m}/{e}/{x}": [] for m, e, x in configs}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        # Repeats interleave the configurations, so a burst of load elsewhere on the machine
        # spreads over all of them instead of spoiling one.
        for repeat in range(args.repeats):
            for mode, executor, sender in configs:
                name = f"{mode}/{executor}/{sender}"
                runs[name].append(run_config(mode, executor, sender, args, Path(tmp)))
                one = _summarise(name, args.rate, runs[name][-1:])
                print(f"[{repeat + 1}/{args.repeats}] {name:<24} lost {one['lost']:>4}/"
                      f"{one['sent']}  median {one['latency_us'].get('median', float('nan')):7.1f}"
                      f" us  p99 {one['latency_us'].get('p99', float('nan')):8.1f} us", flush=True)
    results = [_summarise(name, args.rate, r) for name, r in runs.items()]
    base = next(r for r in results if r["name"] == BASELINE)
    for r in results:
        for stat in ("median", "p99"):
            b, v = base["latency_us"].get(stat), r["latency_us"].get(stat)
            r[f"ratio_{stat}_vs_baseline"] = (v / b) if b and v else None
    process_runs = [r for r in results if r["name"].startswith("process/") and r["received"]]
    best = min(process_runs, key=lambda r: (r["lost"], r["latency_us"]["p99"]))
    report = {
        "benchmark": "bench_transport",
        "baseline": BASELINE,
        "best_receiver_between_processes": best["name"],
        "meta": {"rclpy": getattr(rclpy, "__version__", None) or _dist_version("ros-rclpy"),
                 "rmw": os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)"),
                 "python": platform.python_version(), "cpus": os.cpu_count(),
                 "loadavg_before": load_before, "loadavg_after": os.getloadavg(),
                 "seconds": args.seconds, "rate_hz": args.rate, "repeats": args.repeats,
                 "domain": args.domain,
                 "topic": "/evrr/motor_state (reliable, keep last 100)"},
        "results": results,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"wrote {out}; best between processes: {best['name']}")
    return 0


def _dist_version(name: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


if __name__ == "__main__":
    raise SystemExit(main())
