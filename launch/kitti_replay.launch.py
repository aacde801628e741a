"""Replay a KITTI bag (written by kitti_to_bag) into vo_node, with sim time. Needs a full ROS 2 install.

    ros2 launch yolopoint_ros kitti_replay.launch.py bag:=/path/to/kitti00_bag [rate:=1.0] \
        [frontend:=orb] [weights:=/path/to/YOLOPointS_kitti.pth.tar] [trajectory_file:=traj00.txt]
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

CAMERA_TOPICS = {
    "left/image_rect": "/kitti/camera_gray_left/image_raw",
    "left/camera_info": "/kitti/camera_gray_left/camera_info",
    "right/image_rect": "/kitti/camera_gray_right/image_raw",
    "right/camera_info": "/kitti/camera_gray_right/camera_info",
}


def generate_launch_description() -> LaunchDescription:
    config = os.path.join(get_package_share_directory("yolopoint_ros"), "config")
    arguments = [
        DeclareLaunchArgument("bag", description="rosbag2 folder written by kitti_to_bag"),
        DeclareLaunchArgument("rate", default_value="1.0", description="playback rate"),
        DeclareLaunchArgument("frontend", default_value="yolopoint", description="yolopoint, orb or sift"),
        DeclareLaunchArgument("weights", default_value="", description="YOLOPoint checkpoint; empty = the bundled one"),
        DeclareLaunchArgument("trajectory_file", default_value="", description="KITTI poses written per frame"),
    ]
    vo_node = Node(
        package="yolopoint_ros",
        executable="vo_node",
        parameters=[
            os.path.join(config, "vo.yaml"),
            os.path.join(config, "kitti.yaml"),
            {
                "use_sim_time": True,
                "frontend": LaunchConfiguration("frontend"),
                "weights": LaunchConfiguration("weights"),
                "trajectory_file": LaunchConfiguration("trajectory_file"),
            },
        ],
        remappings=list(CAMERA_TOPICS.items()),
        output="screen",
    )
    bag_player = Node(
        package="yolopoint_ros",
        executable="bag_player",
        arguments=[LaunchConfiguration("bag"), "--rate", LaunchConfiguration("rate"),
                   "--topics", *CAMERA_TOPICS.values(), "--wait-for-subscribers"],
        output="screen",
    )
    return LaunchDescription([*arguments, vo_node, bag_player])
