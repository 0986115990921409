from setuptools import find_packages, setup

package_name = "cdpr_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", ["launch/stack.launch.py"]),
        ("share/" + package_name + "/config", ["config/foxglove_layout.json"]),
        # bin/ keeps `cdpr` on PATH; ros2 run looks in lib/<package>: the node executables again there
        ("lib/" + package_name, ["ros2_run/recorder", "ros2_run/fault_relay", "ros2_run/foxglove_bridge"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="CDPR stack maintainers",
    maintainer_email="maintainers@cdpr-stack.org",
    description="Scenario configs, process orchestration, rosbag record/replay, topic tools, report and the cdpr CLI.",
    license="Apache-2.0",
    package_data={package_name: ["config/*.yaml"]},
    entry_points={
        "console_scripts": [
            "cdpr = cdpr_bringup.cli:main",
            "recorder = cdpr_bringup.orchestration.recorder_node:main",
            "fault_relay = cdpr_bringup.orchestration.fault_relay:main",
            "foxglove_bridge = cdpr_bringup.tools.foxglove_bridge:main",
        ],
    },
)
