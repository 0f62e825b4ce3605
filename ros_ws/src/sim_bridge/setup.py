"""ament_python package 'sim_bridge'; also installable with pip (pip install -e)."""
from setuptools import find_packages, setup

PACKAGE = "sim_bridge"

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
    description="PyBullet stand-in world for the arm, camera and objects; scenarios; scripted demonstrator; data generation",
    license="Apache-2.0",
    entry_points={
        # Node entry points are added by the graph issue, one per node, named after it.
        "console_scripts": [
            "sim_bridge_node = sim_bridge.sim_bridge_node:main",
            "operator_node = sim_bridge.operator_node:main",
        ],
    },
)
