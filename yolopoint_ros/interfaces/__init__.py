"""tf2_msgs and vision_msgs as data: each a standard ament_cmake interface package (package.xml,
CMakeLists.txt, msg/*.msg). The one source of their definitions, for the install step that builds them
where no ROS install provides them (`python -m yolopoint_ros.interfaces.build`) and for the rosbags
typestore (yolopoint_ros.data.bag)."""

from pathlib import Path

INTERFACES_DIR = Path(__file__).parent
INTERFACE_PACKAGES = ("tf2_msgs", "vision_msgs")


def msg_definitions(package: str) -> dict[str, str]:
    """'<package>/msg/<Type>' -> the .msg text, for every message of `package`."""
    return {f"{package}/msg/{path.stem}": path.read_text()
            for path in sorted((INTERFACES_DIR / package / "msg").glob("*.msg"))}
