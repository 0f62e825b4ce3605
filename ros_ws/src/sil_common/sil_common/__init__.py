"""The one contract module (symbols, tasks, topics, QoS, frames) and the node toolkit (QoS
profiles, message conversion, parameter and spin helpers) shared by every package."""
