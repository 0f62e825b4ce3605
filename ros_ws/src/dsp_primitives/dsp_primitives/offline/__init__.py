"""Offline tools: the primitive demonstrations' files, fitting and the LASA benchmark. Run by
hand or through make, never in the graph; those that need the simulated world (recording the
demonstrations, the controller benchmark) are in ``sim_bridge.offline``."""
