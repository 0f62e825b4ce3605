"""Offline tools: primitive demonstrations, fitting, the controller benchmark in the world and the
LASA benchmark. Run by hand or through make, never in the graph."""
