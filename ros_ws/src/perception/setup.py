"""ament_python package 'perception'; also installable with pip (pip install -e)."""
from setuptools import find_packages, setup

PACKAGE = "perception"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    # The camera calibration ships with the package so colcon and wheel installs find it.
    package_data={PACKAGE: ["calibration.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="SIL developers",
    maintainer_email="dev@sil.invalid",
    description="Object poses from RGB-D images with OpenCV",
    license="Apache-2.0",
    entry_points={
        # Node entry points are added by the graph issue, one per node, named after it.
        "console_scripts": [
            "perception_node = perception.perception_node:main",
        ],
    },
)
