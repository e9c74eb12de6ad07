"""jump_pipeline: driver_node and jump_controller composed in one process (ros2_control's
form): the controller is stepped inside the driver's 1 kHz cycle through a cycle hook, so a
command answers the state of cycle n at cycle n+1 without a DDS hop. Every topic is still
published (the driver publishes the commands it applies) for the monitor and the recorder.

    jump_pipeline --ros-args --params-file config/platform_1dof.yaml \\
        --params-file config/driver.yaml --params-file config/jump_controller.yaml

Each node reads its own params-file section (driver_node:, jump_controller:) and the shared
'/**' model parameters, exactly as when they run as separate processes. The process's
executor is the driver's `executor` parameter (-p driver_node:executor:=single): the composed
controller does not declare one (it runs inside the driver's process and cycle).

Lifecycle: the driver here keeps its own `autostart` (default active): the controller is in
the same process and steps inside the driver's cycle, so no launcher drives the transitions;
the lifecycle services still work (ros2 lifecycle set /driver_node deactivate ...).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from evrr_control.controller.node import JumpControllerNode, controller_help_section
from evrr_control.platform_params import model_help_section
from evrr_msgs_py.node_help import help_requested, print_node_help, summary_of
from evrr_msgs_py.runtime import EvrrNode, run_nodes

from .driver.node import HELP_EXAMPLE, DriverNode, driver_help_section


def compose() -> list[EvrrNode]:
    # The controller validates its configuration first: a bad one never enables anything.
    controller = JumpControllerNode(composed=True)
    try:
        driver = DriverNode(cycle_hook=controller.cycle_hook(), bind_cycle=controller.bind_cycle)
    except BaseException:
        controller.destroy_node()
        raise
    # Closed in reverse order: the driver (zero current, disable) before the controller.
    return [controller, driver]


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv if argv is None else argv)
    if help_requested(args):  # before anything touches ROS: --help never starts the loop
        return print_node_help(
            "jump_pipeline", summary_of(__doc__),
            [driver_help_section(), controller_help_section(), model_help_section()],
            example=HELP_EXAMPLE.format(prog="jump_pipeline",
                                        more=" --params-file config/jump_controller.yaml"))
    return run_nodes(compose, args)


if __name__ == "__main__":
    raise SystemExit(main())
