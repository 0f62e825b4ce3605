"""ament_python package 'recordings'; also installable with pip (pip install -e)."""
from setuptools import find_packages, setup

PACKAGE = "recordings"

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
    description="Teleoperation recordings (MCAP): the reader, automatic labels, and conversion "
                "into the demonstration data set format",
    license="Apache-2.0",
)
