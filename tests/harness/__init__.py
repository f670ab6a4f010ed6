"""rclpy test harness: isolated DDS domains, background executors, node processes."""
