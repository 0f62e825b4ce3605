"""ament_python package 'sil_common'; also installable with pip (pip install -e)."""
from setuptools import find_packages, setup

PACKAGE = "sil_common"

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
    description="The one contract module (symbols, tasks, topics, QoS, frames) and the node toolkit",
    license="Apache-2.0",
)
