"""Offline tools: training, the offline (Table 1) evaluation, the label-ceiling probe and the
allocator setting they share. Run by hand or through make, never in the graph."""
