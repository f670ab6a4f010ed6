"""ROS glue shared by every node: conversions, QoS, typed parameters, client session."""
