"""What the executables of ros/ share: message classes by type name, the `--ros-args` split, a stop event set by
SIGINT or SIGTERM (so each one finishes its work and exits cleanly), and rclpy start-up."""

from __future__ import annotations

import contextlib
import importlib
import os
import re
import signal
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from yolopoint_ros.data.text import numbered_lines
from yolopoint_ros.errors import BagError, ConfigError, DatasetError


def message_class(msgtype: str) -> type:
    """The installed Python message class of 'pkg/msg/Name'; BagError when its package is not installed."""
    package, _, name = msgtype.rpartition("/")
    try:
        return getattr(importlib.import_module(package.replace("/", ".")), name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise BagError(
            f"message type {msgtype!r} is not installed ({exc}): source the ROS workspace that defines it"
        ) from exc


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(our arguments, the `--ros-args ... [--]` sections for rclpy.init).

    Done here rather than with rclpy's remove_ros_args, which would also swallow bag_player's --remap FROM:=TO
    values as old-style ROS remapping rules.
    """
    own: list[str] = []
    ros: list[str] = []
    in_ros = False
    for token in argv:
        if token == "--ros-args":
            in_ros = True
            ros.append(token)
        elif in_ros and token == "--":
            in_ros = False
        elif in_ros:
            ros.append(token)
        else:
            own.append(token)
    return own, ros


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT (Ctrl-C) or SIGTERM, so a tool can finish its work and exit cleanly."""
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return stop


PARAMS_FILE_FORMAT = "a ROS 2 parameters file (YAML: the node name, under it ros__parameters, under that name: value)"


def init_ros(name: str, ros_args: list[str]) -> None:
    """rclpy.init with the `--ros-args` sections, leaving the signals to stop_on_signals; ConfigError (one line, the
    file and line) for a malformed ROS argument or params file."""
    try:
        for params_file in _params_files(ros_args):
            numbered_lines(Path(params_file), PARAMS_FILE_FORMAT)  # refuses a missing, unreadable or binary file
    except DatasetError as exc:
        raise ConfigError(str(exc)) from exc
    with _c_stderr_dropped_on_error():
        try:
            rclpy.init(args=[name, *ros_args], signal_handler_options=SignalHandlerOptions.NO)
        except RuntimeError as exc:  # rcl's RCLError: a malformed --ros-args section
            raise _ros_args_error(str(exc), ros_args) from exc


@contextlib.contextmanager
def _c_stderr_dropped_on_error() -> Iterator[None]:
    """Holds back what C code writes on file descriptor 2 meanwhile (rcl logs its refusals there before it raises),
    and passes it on unless the block fails: a refusal is then said once, in the exception's one line."""
    with tempfile.TemporaryFile() as held:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        held.seek(0)
        sys.stderr.buffer.write(held.read())
        sys.stderr.flush()


def _params_files(ros_args: list[str]) -> list[str]:
    return [value for flag, value in zip(ros_args, ros_args[1:], strict=False) if flag == "--params-file"]


def _ros_args_error(rcl_message: str, ros_args: list[str]) -> ConfigError:
    """rcl's multi-line message (with its C source locations) as one line that names the params file and line."""
    reason = " ".join(re.sub(r", at [^,]*\.c:\d+", "", rcl_message).split())
    parsed = re.search(r"Couldn't parse params file: '--params-file (.*?)'\. Error: (.*?)\.?$", reason)
    if parsed is None:
        return ConfigError(f"cannot use the ROS arguments {' '.join(ros_args)!r}: {reason}; write -p NAME:=VALUE, "
                           "-r FROM:=TO, --params-file FILE (ros2 run --help)")
    path, detail = parsed.groups()
    line = re.search(r"(?:at|near) line (\d+)", detail)
    where = f"{path}:{line.group(1)}" if line and line.group(1) != "0" else path
    return ConfigError(f"{where}: not a valid parameters file ({detail}); expected {PARAMS_FILE_FORMAT}")


def start_node(name: str, ros_args: list[str]) -> Node:
    """init_ros, then a plain node `name`."""
    init_ros(name, ros_args)
    return rclpy.create_node(name)
