"""The project's stand-ins for ros2launch, ros2cli and rosbag2: the launcher, the topic tool, the
MCAP recorder and its node, the run report and the closed-loop episode classifier that reads it.
They start, watch and record the node graph; none of them runs inside it."""
