"""ament_python package 'teleop'; also installable with pip (pip install -e)."""
from setuptools import find_packages, setup

PACKAGE = "teleop"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="SIL developers",
    maintainer_email="dev@sil.invalid",
    description="Teleoperation: a tool twist and a gripper command drive the arm through IK",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "teleop_node = teleop.teleop_node:main",
        ],
    },
)
