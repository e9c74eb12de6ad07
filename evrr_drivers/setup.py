"""ament_python package evrr_drivers; also pip-installable (executables land on PATH)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "evrr_drivers"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    package_data={PACKAGE: ["*.yaml", "data/*"], PACKAGE + ".canopen_backend": ["*.eds"]},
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
    install_requires=["numpy", "python-can", "canopen", "pysoem", "PyYAML", "evrr_msgs_py",
                      "evrr_control"],
    python_requires=">=3.11",
    zip_safe=True,
    maintainer="EVRR-K developers",
    maintainer_email="dev@evrr.invalid",
    description="EVRR-K Elmo/CiA 402 drive layer (sim, MuJoCo, CANopen and EtherCAT backends), the 1 kHz driver node, the launcher and the jump command.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "driver_node = evrr_drivers.driver.node:main",
            "elmo_emulator = evrr_drivers.canopen_backend.emulator_cli:main",
            "ethercat_emulator = evrr_drivers.ethercat_backend.emulator:main",
            "evrr_launch = evrr_drivers.launcher:main",
            "evrr_jump = evrr_drivers.jump_cli:main",
            "jump_pipeline = evrr_drivers.composed:main",
        ],
    },
)
