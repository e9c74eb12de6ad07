"""Test publisher: numbered samples (contract_traffic) on contract topics at a fixed rate.

python -m tests.support.contract_pub --topics all --rate 1000 --count 5000 [--qos lossless]
    [--subscribers 1] [--linger 30]

Waits until every publisher has --subscribers matched subscriptions, prints 'START', publishes
--count samples per topic from a thread with absolute deadlines on the monotonic clock (no
catch-up skipping: late samples go out back to back), waits until every reliable sample is
acknowledged, prints 'DONE {json}' and then lingers (so latched data stays available) until
SIGINT/SIGTERM or --linger seconds. Exit 0 on success, 1 on timeout, 2 on bad arguments.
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
from rclpy.duration import Duration
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from .contract_traffic import qos_for, sample_msg, topic_list


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--topics", default="all")
    parser.add_argument("--rate", type=float, default=1000.0, help="samples per second per topic")
    parser.add_argument("--count", type=int, default=5000, help="samples per topic")
    parser.add_argument("--qos", default="lossless", choices=("contract", "lossless"))
    parser.add_argument("--subscribers", type=int, default=1, help="wait for this many matches")
    parser.add_argument("--match-timeout", type=float, default=20.0)
    parser.add_argument("--linger", type=float, default=60.0)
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
    node = rclpy.create_node("contract_pub")
    pubs = [(spec, node.create_publisher(spec.msg_type, spec.name, qos_for(spec, args.qos)))
            for spec in specs]
    code = 0
    try:
        deadline = time.monotonic() + args.match_timeout
        while any(p.get_subscription_count() < args.subscribers for _, p in pubs):
            if stop.is_set() or time.monotonic() > deadline:
                missing = [s.name for s, p in pubs if p.get_subscription_count() < args.subscribers]
                print(f"error: no subscriber matched on {missing}", file=sys.stderr, flush=True)
                return 1
            time.sleep(0.01)
        print("START", flush=True)
        period_ns = int(1e9 / args.rate)
        start = time.monotonic_ns()
        late = 0
        for n in range(args.count):
            if stop.is_set():
                break
            due = start + n * period_ns
            wait = due - time.monotonic_ns()
            if wait > 0:
                time.sleep(wait / 1e9)
            elif wait < -period_ns:
                late += 1
            for spec, pub in pubs:
                pub.publish(sample_msg(spec, n))
        elapsed = (time.monotonic_ns() - start) / 1e9
        acked = all(
            p.wait_for_all_acked(Duration(seconds=10.0))
            for s, p in pubs if p.qos_profile.reliability == ReliabilityPolicy.RELIABLE
        )
        print("DONE " + json.dumps({"sent": n + 1, "elapsed_s": elapsed,
                                     "late_cycles": late, "acked": acked}), flush=True)
        code = 0 if acked else 1
        stop.wait(args.linger)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
