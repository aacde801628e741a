"""The VO engine: camera model, matching, dynamic-box filter, motion estimation, tracks (no ROS)."""
