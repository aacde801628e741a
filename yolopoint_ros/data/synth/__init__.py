"""Synthetic KITTI-format world: procedural streets and traffic rendered exactly into rectified stereo."""
