"""ament_python package 'sil_tools'; also installable with pip (pip install -e)."""
from setuptools import find_packages, setup

PACKAGE = "sil_tools"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    # The loopback-only Fast DDS profile the launcher and the topic tool hand to rmw_fastrtps,
    # and the labelling page the label server serves.
    package_data={PACKAGE: ["fastdds_localhost.xml", "label_page/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="SIL developers",
    maintainer_email="dev@sil.invalid",
    description="Launcher, topic tool, MCAP recorder, run report and labelling page: the stand-ins "
                "for ros2launch, ros2cli and rosbag2",
    license="Apache-2.0",
    entry_points={
        # Command-line tools, on PATH the way `ros2` is in a sourced workspace: .venv/bin/...
        "console_scripts": [
            "sil-launch = sil_tools.launcher:main",
            "sil-topic = sil_tools.topic_tool:main",
            "recorder_node = sil_tools.recorder_node:main",
            "sil-label = sil_tools.label_server:main",
        ],
    },
)
