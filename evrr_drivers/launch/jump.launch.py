"""ros2 launch evrr_drivers jump.launch.py [backend:=sim|canopen] [bag_dir:=...]
    [pipeline:=composed|processes] [clock:=realtime|lockstep]
    [driver_state:=active|inactive|unconfigured]

The same nodes and parameters files as `evrr_launch` (both read evrr_drivers.bringup).
A managed node (pipeline:=processes: driver_node) starts unconfigured and is taken to
driver_state by lifecycle events, as a controller spawner does: configure at start, activate
once it is inactive (launch_ros makes its service clients before the process starts). A
configure the driver refuses leaves it unconfigured with its reason in its output; nothing is
enabled. Composed (jump_pipeline), the driver goes to driver_state by itself (its autostart).
"""

import tempfile

import yaml
from evrr_drivers.bringup import jump_pipeline
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition


def _nodes(context):
    backend = LaunchConfiguration("backend").perform(context)
    bag_dir = LaunchConfiguration("bag_dir").perform(context) or None
    form = LaunchConfiguration("pipeline").perform(context)
    clock = LaunchConfiguration("clock").perform(context)
    driver_state = LaunchConfiguration("driver_state").perform(context)
    actions = []
    for spec in jump_pipeline(backend=backend, bag_dir=bag_dir, form=form, clock=clock,
                              driver_state=driver_state):
        # Overrides per node section (a composed process hosts two nodes with their own
        # parameters), parsed as YAML like `-p`, in a params file after the shipped ones.
        sections = {node: {"ros__parameters": {k: yaml.safe_load(v) for k, v in params.items()}}
                    for node, params in spec.overrides.items()}
        with tempfile.NamedTemporaryFile("w", suffix=f"_{spec.name}.yaml", delete=False) as f:
            yaml.safe_dump(sections, f)
        kwargs = dict(
            package=spec.package,
            executable=spec.executable,
            name=None if spec.composed else spec.name,
            parameters=[str(p) for p in spec.params_files] + [f.name],
            output="screen",
            additional_env={"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"},
        )
        if spec.lifecycle_goal is None:
            actions.append(Node(**kwargs))
        else:
            actions += _managed(LifecycleNode(namespace="", **kwargs), spec.lifecycle_goal)
    return actions


def _managed(node, goal: str) -> list:
    """The node, then the transitions to `goal` (unconfigured: none)."""
    def change(transition_id: int) -> EmitEvent:
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=transition_id))

    actions = [node]
    if goal == "active":
        actions.append(RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=node, start_state="configuring", goal_state="inactive",
            entities=[change(Transition.TRANSITION_ACTIVATE)])))
    if goal in ("inactive", "active"):
        actions.append(change(Transition.TRANSITION_CONFIGURE))
    return actions


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("backend", default_value="sim", description="sim | canopen"),
        DeclareLaunchArgument("bag_dir", default_value="", description="monitor bag directory"),
        DeclareLaunchArgument("pipeline", default_value="composed",
                              description="composed | processes"),
        DeclareLaunchArgument("clock", default_value="realtime",
                              description="realtime | lockstep (simulated backends)"),
        DeclareLaunchArgument("driver_state", default_value="active",
                              description="lifecycle state to leave driver_node in: "
                              "active | inactive | unconfigured (then: ros2 lifecycle set "
                              "/driver_node configure, activate); pipeline:=processes: "
                              "driven there by lifecycle events, composed: its autostart"),
        OpaqueFunction(function=_nodes),
    ])
