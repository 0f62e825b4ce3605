"""Suite-wide settings, applied before any test module imports torch or numpy.

On 2 shared cores, intra-op thread pools fight each other and the ROS node processes the graph
tests start: one thread per process was measured 5x faster than two for the training smoke test.
"""
import os

for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(var, "1")
# Processes the tests start stay on this host unless a test says otherwise.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def pytest_sessionstart(session):
    # Torch reads OMP_NUM_THREADS when it loads, but a library imported before this file may
    # already have loaded it; pin it explicitly too.
    import torch
    torch.set_num_threads(1)
