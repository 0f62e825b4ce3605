"""Offline tools: demonstration data generation, the demonstrator benchmark and the data-set
statistics. Run by hand or through make, never in the graph."""
