"""ament_python package definition; also a plain pip-installable package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "yolopoint_ros"

# Console scripts are added here as each tool really works (no placeholders).
CONSOLE_SCRIPTS = [
]

setup(
    name=PACKAGE,
    version="0.1.0",
    description="ROS 2 visual odometry with YOLOPoint (keypoints, descriptors, boxes in one pass)",
    license="GPL-3.0-only",
    python_requires=">=3.10",
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={PACKAGE: ["weights/*.pth.tar"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=[
        "torch>=2.1",
        "numpy>=1.24",
        "opencv-python-headless>=4.8",
        "rosbags>=0.10",
    ],
    extras_require={
        "ros": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces"],
        "test": ["pytest>=8", "pytest-timeout", "ruff", "hypothesis", "mcap"],
    },
    zip_safe=False,
    entry_points={"console_scripts": CONSOLE_SCRIPTS},
)
