"""Nodes that declare only the `executor` parameter, for the executor-rule tests
(evrr_msgs_py.runtime.executor_of): run_nodes logs the one it picked ('executor: <kind>');
once spinning each prints 'FROZEN <n>', the objects run_nodes froze (freeze_startup_heap).

Run: python -m tests.support.executor_node [--two] [--ros-args ...]
  --two: two nodes composed in one process (exec_a, exec_b), as jump_pipeline composes two.
"""

from __future__ import annotations

import gc
import sys

from evrr_msgs_py.params import ParamSpec, declare_parameters
from evrr_msgs_py.runtime import EXECUTORS, EvrrNode, run_nodes

SPECS = (ParamSpec("executor", "single", "rclpy executor", choices=EXECUTORS),)


class ExecutorNode(EvrrNode):
    def __init__(self, name: str) -> None:
        super().__init__(name)
        declare_parameters(self, SPECS)
        print(f"READY {self.get_fully_qualified_name()}", flush=True)
        # Once spinning: how much of the start-up heap run_nodes took out of the collector's view.
        self._frozen_timer = self.create_timer(0.05, self._report_frozen)

    def _report_frozen(self) -> None:
        self._frozen_timer.cancel()
        print(f"FROZEN {gc.get_freeze_count()}", flush=True)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv if argv is None else argv)
    two = "--two" in args[1:args.index("--ros-args") if "--ros-args" in args else len(args)]
    if two:
        args.remove("--two")
    names = ["exec_a", "exec_b"] if two else ["exec_a"]
    return run_nodes(lambda: [ExecutorNode(n) for n in names], args)


if __name__ == "__main__":
    raise SystemExit(main())
