"""Builds tf2_msgs and vision_msgs from their definitions into this virtualenv, against the rosidl
generator wheels (the `ros-build` extra); `make install` runs it as `python -m yolopoint_ros.interfaces.build`.

Builds nothing where a ROS install (a sourced /opt/ros/jazzy) provides rclpy, or where the stamp shows
that the last build matches this venv's ROS wheels, CPython, numpy and the definitions. The packages are
installed into the venv prefix, where the wheels' start-up hook finds their libraries: nothing to source.
"""

import hashlib
import importlib.metadata
import importlib.util
import os
import platform
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

from yolopoint_ros.interfaces import INTERFACE_PACKAGES, INTERFACES_DIR

PREFIX = Path(sys.prefix)
STAMP = PREFIX / ".interfaces-stamp"
FIX_WHEEL_INCLUDES = INTERFACES_DIR / "fix_wheel_includes.cmake"


def _outside_venv(module: str) -> Path | None:
    """The directory `module` is imported from when that is not this venv (a sourced ROS install), else None."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None or Path(spec.origin).is_relative_to(PREFIX):
        return None
    return Path(spec.origin).parents[1]


def stamp_key() -> str:
    """What the built libraries are tied to: the ROS wheels, CPython, numpy, and the definitions."""
    wheels = sorted(f"{d.metadata['Name']}=={d.version}" for d in importlib.metadata.distributions()
                    if d.metadata["Name"].lower().startswith("ros-"))
    definitions = hashlib.sha256()
    for path in sorted(p for package in INTERFACE_PACKAGES for p in (INTERFACES_DIR / package).rglob("*")):
        if path.is_file():
            definitions.update(path.relative_to(INTERFACES_DIR).as_posix().encode() + path.read_bytes())
    definitions.update(FIX_WHEEL_INCLUDES.read_bytes())
    lines = [f"CPython {platform.python_version()}", f"numpy {importlib.metadata.version('numpy')}",
             *wheels, f"definitions {definitions.hexdigest()}"]
    return "\n".join(lines) + "\n"


def check_toolchain() -> None:
    """Stops with the Debian packages to install when cmake, a C++ compiler or the Python headers are missing."""
    missing = [name for name, present in (
        ("cmake", shutil.which("cmake")),
        ("a C++ compiler", shutil.which(os.environ.get("CXX", "c++"))),
        ("the Python headers", Path(sysconfig.get_paths()["include"], "Python.h").is_file()),
    ) if not present]
    if missing:
        sys.exit(f"building tf2_msgs and vision_msgs needs {', '.join(missing)}: "
                 "install them with `apt-get install cmake g++ python3-dev`, then run `make install` again")
    if not (PREFIX / "share" / "rosidl_default_generators").is_dir():
        sys.exit(f"no rosidl generators in {PREFIX}: install them with `pip install -e '.[ros,ros-build]'`")


def build(package: str, build_dir: Path) -> None:
    """Configures, builds and installs one interface package into the venv prefix."""
    env = dict(os.environ, AMENT_PREFIX_PATH=str(PREFIX), CMAKE_PREFIX_PATH=str(PREFIX),
               PATH=os.pathsep.join([str(PREFIX / "bin"), os.environ.get("PATH", "")]))
    configure = ["cmake", "-S", str(INTERFACES_DIR / package), "-B", str(build_dir),
                 f"-DCMAKE_INSTALL_PREFIX={PREFIX}", f"-DPython3_EXECUTABLE={sys.executable}",
                 f"-DCMAKE_PROJECT_INCLUDE={FIX_WHEEL_INCLUDES}", "-DBUILD_TESTING=OFF"]
    for command in (configure, ["cmake", "--build", str(build_dir), f"-j{os.cpu_count()}"],
                    ["cmake", "--install", str(build_dir)]):
        result = subprocess.run(command, env=env, capture_output=True, text=True)
        if result.returncode != 0:
            sys.exit(f"{package}: `{' '.join(command)}` failed:\n{result.stdout[-4000:]}{result.stderr[-4000:]}")


def main() -> None:
    ros_install = _outside_venv("rclpy")
    if ros_install:
        missing = [package for package in INTERFACE_PACKAGES if _outside_venv(package) is None]
        if missing:
            sys.exit(f"the ROS install at {ros_install} lacks {', '.join(missing)}: install it with "
                     f"`apt-get install {' '.join('ros-jazzy-' + p.replace('_', '-') for p in missing)}`")
        print(f"tf2_msgs and vision_msgs: from the ROS install at {ros_install}, nothing to build")
        return
    if sys.prefix == sys.base_prefix:
        sys.exit(f"{sys.executable} is not a virtualenv: tf2_msgs and vision_msgs are built into a venv's prefix")
    key = stamp_key()
    if STAMP.is_file() and STAMP.read_text() == key:
        print(f"tf2_msgs and vision_msgs: up to date in {PREFIX}")
        return
    check_toolchain()
    with tempfile.TemporaryDirectory(prefix="yolopoint_interfaces_") as build_root:
        for package in INTERFACE_PACKAGES:
            print(f"building {package} into {PREFIX}", flush=True)
            build(package, Path(build_root, package))
    STAMP.write_text(key)


if __name__ == "__main__":
    main()
