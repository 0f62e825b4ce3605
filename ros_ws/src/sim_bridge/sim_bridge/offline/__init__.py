"""Offline tools that drive the simulated world: demonstration data generation, the
demonstrator benchmark, the data-set statistics, the teaching of motion-primitive
demonstrations and the controller benchmark. Run by hand or through make, never in the graph."""
