"""ament_python package evrr_control; also pip-installable (executables land on PATH)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "evrr_control"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={PACKAGE: ["*.yaml", "*.eds", "data/*", "sim_mujoco/*.xml"]},
    include_package_data=True,
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/launch", glob("launch/*.py")),
        ("share/" + PACKAGE + "/config", glob("config/*.yaml")),
    ],
    # rclpy and the message packages come from apt on a ROS machine and from the
    # ros-jazzy-* wheels elsewhere (ros2_ws/requirements.lock); not listed here so
    # that an apt ROS install is not shadowed by pip.
    # mujoco: the sim_mujoco engine only, imported lazily (the rest works without it).
    # numba: the plant's compiled kernel (model/plant_kernel.py; the 1 kHz budget, issue 10),
    # imported on the first plant built; without it the same code runs as Python, slower.
    install_requires=["numpy", "scipy", "matplotlib", "PyYAML", "mcap", "rosbags", "mujoco",
                      "numba", "evrr_msgs_py"],
    python_requires=">=3.11",
    zip_safe=True,
    maintainer="EVRR-K developers",
    maintainer_email="dev@evrr.invalid",
    description="EVRR-K knee model, design optimizer, jump controller, monitor/recorder, bag analysis and replay.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "optimize = evrr_control.design.optimize_cli:main",
            "mechanism_explorer = evrr_control.design.explorer_cli:main",
            "jump_controller = evrr_control.controller.node:main",
            "monitor = evrr_control.monitor.node:main",
            "analyze = evrr_control.analysis.analyze_cli:main",
            "replay = evrr_control.analysis.replay_cli:main",
            "physics_crosscheck = evrr_control.sim_mujoco.crosscheck_cli:main",
            "physics_ablation = evrr_control.sim_mujoco.ablation_cli:main",
        ],
    },
)
