from setuptools import find_packages, setup

package_name = "cdpr_sim"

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
    description="100 Hz plant simulator of a suspended CDPR with cable wrapping on a cylinder, and plant backends.",
    license="Apache-2.0",
    package_data={package_name: ["config/*.yaml"]},
    entry_points={
        "console_scripts": [
            "plant = cdpr_sim.plant_node:main",
            "drive_emulator = cdpr_sim.drive_emulator:main",
        ],
    },
)
