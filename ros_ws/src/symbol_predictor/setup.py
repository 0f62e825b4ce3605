"""ament_python package 'symbol_predictor'; also installable with pip (pip install -e)."""
from setuptools import find_packages, setup

PACKAGE = "symbol_predictor"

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
    description="Frame embeddings, seq2seq symbol prediction, action queue",
    license="Apache-2.0",
    entry_points={
        # Node entry points are added by the graph issue, one per node, named after it.
        "console_scripts": [
            "embedding_node = symbol_predictor.embedding_node:main",
            "symbol_predictor_node = symbol_predictor.symbol_predictor_node:main",
            "action_queue_node = symbol_predictor.action_queue_node:main",
        ],
    },
)
