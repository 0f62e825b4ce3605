"""The one contract module (symbols, tasks, topics, QoS, frames) and shared ROS-free utilities."""
