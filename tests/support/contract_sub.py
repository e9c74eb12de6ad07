"""Test subscriber: receives numbered samples (contract_traffic) and checks them.

python -m tests.support.contract_sub --topics all --count 5000 --out result.json
    [--qos lossless] [--executor single|multi|events] [--timeout 60]

Prints 'READY' once subscribed; ends when every topic got --count messages, when messages
came and then none for --idle seconds (the rest was lost), on timeout, or on SIGINT/SIGTERM, and writes per topic: received, matching (i-th message == sample i), the first
mismatch, and receive times of first/last. Exit 0 when every topic is complete and matching.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

import rclpy
from evrr_msgs_py.ros_env import RosEnvironmentError, apply_network_defaults
from evrr_msgs_py.runtime import EXECUTORS, make_executor, shutdown_rclpy
from rclpy.signals import SignalHandlerOptions

from .contract_traffic import decode, qos_for, sample_value, topic_list


class TopicCheck:
    def __init__(self, spec, expected: int) -> None:
        self.spec = spec
        self.expected = expected
        self.received = 0
        self.matching = 0
        self.first_mismatch: str | None = None
        self.first_ns = self.last_ns = 0

    def __call__(self, msg) -> None:
        now = time.monotonic_ns()
        value = decode(self.spec, msg)
        if value == sample_value(self.spec, self.received):
            self.matching += 1
        elif self.first_mismatch is None:
            self.first_mismatch = f"message {self.received}: {value!r}"
        self.first_ns = self.first_ns or now
        self.last_ns = now
        self.received += 1

    @property
    def complete(self) -> bool:
        return self.received >= self.expected

    def result(self) -> dict:
        return {"received": self.received, "matching": self.matching,
                "first_mismatch": self.first_mismatch,
                "span_s": (self.last_ns - self.first_ns) / 1e9}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--topics", default="all")
    parser.add_argument("--count", type=int, default=5000)
    parser.add_argument("--qos", default="lossless", choices=("contract", "lossless"))
    parser.add_argument("--executor", default="events", choices=EXECUTORS)
    parser.add_argument("--timeout", type=float, default=60.0)
    parser.add_argument("--idle", type=float, default=3.0)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    try:
        apply_network_defaults()
        specs = topic_list(args.topics)
    except (RosEnvironmentError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("contract_sub")
    checks = [TopicCheck(spec, args.count) for spec in specs]
    for check in checks:
        node.create_subscription(check.spec.msg_type, check.spec.name, check,
                                 qos_for(check.spec, args.qos))
    executor = make_executor(args.executor)
    executor.add_node(node)
    print("READY", flush=True)
    deadline = time.monotonic() + args.timeout
    try:
        while not stop.is_set() and time.monotonic() < deadline:
            if all(c.complete for c in checks):
                break
            last = max(c.last_ns for c in checks)
            if last and time.monotonic_ns() - last > args.idle * 1e9:
                break
            executor.spin_once(timeout_sec=0.05)
    finally:
        results = {c.spec.name: c.result() for c in checks}
        with open(args.out, "w") as f:
            json.dump(results, f, indent=1)
        ok = all(c.complete and c.matching == c.received == args.count for c in checks)
        shutdown_rclpy(executor, [node], 0 if ok else 1)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
