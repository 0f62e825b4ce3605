"""The one contract module (symbols, tasks, topics, QoS, frames), the node toolkit (QoS
profiles, message conversion, parameter and spin helpers) and the file formats (data set, labels,
recordings) shared by every package."""
