"""ros2 launch evrr_drivers jump.launch.py [backend:=sim|canopen] [bag_dir:=...]
    [pipeline:=composed|processes] [clock:=realtime|lockstep]
    [driver_state:=active|inactive|unconfigured]

The same nodes and parameters files as `evrr_launch` (both read evrr_drivers.bringup).
"""

import tempfile

import yaml
from evrr_drivers.bringup import jump_pipeline
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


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
        actions.append(
            Node(
                package=spec.package,
                executable=spec.executable,
                name=None if spec.composed else spec.name,
                parameters=[str(p) for p in spec.params_files] + [f.name],
                output="screen",
                additional_env={"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"},
            )
        )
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
                              description="lifecycle state driver_node takes by itself: "
                              "active | inactive | unconfigured (then: ros2 lifecycle set "
                              "/driver_node configure, activate)"),
        OpaqueFunction(function=_nodes),
    ])
