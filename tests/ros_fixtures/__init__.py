"""Demo nodes and helpers for the ROS infrastructure tests (launcher, topic tool, recorder)."""
