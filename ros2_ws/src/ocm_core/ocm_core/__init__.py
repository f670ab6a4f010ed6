"""The model of the cell (ROS-free, numpy only). Every package imports it; none rewrites it."""
