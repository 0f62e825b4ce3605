"""Offline tools: the perception benchmark and the colour calibration, with the
simulator's ground truth they score against. Run by hand or through make, never in the graph."""
