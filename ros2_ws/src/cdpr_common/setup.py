from setuptools import find_packages, setup

package_name = "cdpr_common"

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
    description="ROS 2 glue shared by the CDPR nodes.",
    license="Apache-2.0",
    package_data={package_name: ["config/*.yaml", "config/*.xml"]},
    entry_points={
        "console_scripts": ["container = cdpr_common.container:main"],
    },
)
