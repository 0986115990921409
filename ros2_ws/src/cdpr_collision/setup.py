from setuptools import find_packages, setup

package_name = "cdpr_collision"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="CDPR stack maintainers",
    maintainer_email="maintainers@cdpr-stack.org",
    description="Collision detection, cable identification and time-varying tension-bound management for CDPRs.",
    license="Apache-2.0",
    package_data={package_name: ["config/*.yaml"]},
    entry_points={
        "console_scripts": [
            "collision_detector = cdpr_collision.detector_node:main",
            "tension_manager = cdpr_collision.manager_node:main",
            "state_estimator = cdpr_collision.estimator_node:main",
        ],
    },
)
