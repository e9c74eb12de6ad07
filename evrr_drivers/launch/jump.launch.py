"""ros2 launch evrr_drivers jump.launch.py [backend:=sim|canopen] [bag_dir:=...]

The same nodes and parameters files as `evrr_launch` (both read evrr_drivers.bringup).
"""

from evrr_drivers.bringup import jump_pipeline
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    backend = LaunchConfiguration("backend").perform(context)
    bag_dir = LaunchConfiguration("bag_dir").perform(context) or None
    form = LaunchConfiguration("pipeline").perform(context)
    actions = []
    for spec in jump_pipeline(backend=backend, bag_dir=bag_dir, form=form):
        overrides = {k: v for params in spec.overrides.values() for k, v in params.items()}
        actions.append(
            Node(
                package=spec.package,
                executable=spec.executable,
                name=None if spec.composed else spec.name,
                parameters=[str(p) for p in spec.params_files] + [overrides],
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
        OpaqueFunction(function=_nodes),
    ])
