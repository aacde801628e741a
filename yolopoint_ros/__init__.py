"""yolopoint_ros: visual odometry with YOLOPoint keypoints, descriptors and object boxes for ROS 2."""

__version__ = "0.1.0"
