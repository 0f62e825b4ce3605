"""ament_python package 'sil_common'; also installable with pip (pip install -e)."""
from setuptools import find_packages, setup

PACKAGE = "sil_common"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    # The loopback-only Fast DDS profile the launcher and the topic tool hand to rmw_fastrtps.
    package_data={PACKAGE: ["fastdds_localhost.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="SIL developers",
    maintainer_email="dev@sil.invalid",
    description="The one contract module (symbols, tasks, topics, QoS, frames) and shared ROS-free utilities",
    license="Apache-2.0",
    entry_points={
        # Command-line tools, on PATH the way `ros2` is in a sourced workspace: .venv/bin/...
        "console_scripts": [
            "sil-launch = sil_common.launcher:main",
            "sil-topic = sil_common.topic_tool:main",
        ],
    },
)
