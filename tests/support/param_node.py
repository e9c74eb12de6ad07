"""A tiny node on evrr_msgs_py.params + runtime, for the parameter tests.

On start it publishes its declared parameter values as JSON on PARAMS_TOPIC (latched) and
prints them as one line 'PARAMS {json}'; then it spins until SIGINT/SIGTERM.
It traces what it creates, one line each: 'TRACE node_created', 'TRACE declared <name>',
'TRACE publisher <topic>' -- so a test can tell exactly how far a rejected start got.
Run: python -m tests.support.param_node [--ros-args --params-file F -p name:=value ...]
"""

from __future__ import annotations

import json
import sys

from evrr_msgs_py.params import ParamSpec, declare_parameters
from evrr_msgs_py.runtime import EvrrNode, run_node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

NODE_NAME = "param_node"
PARAMS_TOPIC = "/evrr_test/param_node/values"
PARAMS_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)

SPECS = (
    ParamSpec("rate_hz", 1000.0, "loop rate", unit="Hz", min=1.0, max=5000.0),
    ParamSpec("count", 3, "a bounded count", min=0, max=100),
    ParamSpec("mode", "sim", "backend", choices=("sim", "canopen")),
    ParamSpec("enabled", True, "a flag"),
    ParamSpec("a", "default", "precedence probe a"),
    ParamSpec("b", "default", "precedence probe b"),
    ParamSpec("c", "default", "precedence probe c"),
)


def trace(what: str) -> None:
    print(f"TRACE {what}", flush=True)


class ParamNode(EvrrNode):
    def __init__(self) -> None:
        super().__init__(NODE_NAME)  # declares rclpy's own parameters and publishers: untraced
        self._tracing = True
        trace("node_created")
        self.values = declare_parameters(self, SPECS)
        self.publisher = self.create_publisher(String, PARAMS_TOPIC, PARAMS_QOS)
        text = json.dumps(self.values, sort_keys=True)
        self.publisher.publish(String(data=text))
        print(f"PARAMS {text}", flush=True)

    def declare_parameter(self, name, *args, **kwargs):
        if getattr(self, "_tracing", False):
            trace(f"declared {name}")
        return super().declare_parameter(name, *args, **kwargs)

    def create_publisher(self, msg_type, topic, *args, **kwargs):
        if getattr(self, "_tracing", False):
            trace(f"publisher {topic}")
        return super().create_publisher(msg_type, topic, *args, **kwargs)


def main(argv: list[str] | None = None) -> int:
    return run_node(ParamNode, sys.argv if argv is None else argv)


if __name__ == "__main__":
    raise SystemExit(main())
