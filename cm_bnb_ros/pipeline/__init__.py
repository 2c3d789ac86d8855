"""From events to per-window answers (ROS-free): windows, jobs, solving, the worker pool."""
