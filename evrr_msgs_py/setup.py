"""ament_python package evrr_msgs_py; also pip-installable (executables land on PATH)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "evrr_msgs_py"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={PACKAGE: ["*.yaml", "*.eds", "data/*"]},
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
    install_requires=["PyYAML"],
    python_requires=">=3.11",
    zip_safe=True,
    maintainer="EVRR-K developers",
    maintainer_email="dev@evrr.invalid",
    description="EVRR-K topic contract: topic names, QoS, typed dataclasses over standard ROS 2 messages, parameter tables, ROS environment defaults.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "evrr_topics = evrr_msgs_py.cli:main",
        ],
    },
)
