"""Motion primitives as stable dynamical systems and the 20 Hz controller."""
