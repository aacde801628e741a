"""Files: KITTI-format reader/writer, the synthetic KITTI-format world, rosbag2 read/write."""
