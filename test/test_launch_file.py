"""The launch file names only executables and parameters that exist (ROS `launch` is not installable here,
so the file is read, not run)."""

import ast
import re
from pathlib import Path

from yolopoint_ros.ros.parameters import ALL_PARAMS

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / "launch" / "kitti_replay.launch.py"


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == name]


def test_launch_file_names_existing_executables_and_parameters():
    tree = ast.parse(LAUNCH.read_text())
    scripts = set(re.findall(r'"(\w+) = yolopoint_ros\.', (REPO / "setup.py").read_text()))
    nodes = _calls(tree, "Node")
    assert len(nodes) == 2
    for node in nodes:
        keywords = {k.arg: k.value for k in node.keywords}
        assert ast.literal_eval(keywords["package"]) == "yolopoint_ros"
        assert ast.literal_eval(keywords["executable"]) in scripts
    (vo_node,) = [n for n in nodes if any(k.arg == "executable" and ast.literal_eval(k.value) == "vo_node"
                                          for k in n.keywords)]
    parameters = next(k.value for k in vo_node.keywords if k.arg == "parameters")
    overrides = next(e for e in parameters.elts if isinstance(e, ast.Dict))
    known = {spec.name for spec in ALL_PARAMS} | {"use_sim_time"}
    assert {ast.literal_eval(k) for k in overrides.keys} <= known
    files = {e.args[-1].value for e in parameters.elts if isinstance(e, ast.Call)}
    assert files == {"vo.yaml", "kitti.yaml"} and all((REPO / "config" / f).is_file() for f in files)


def test_launch_remappings_are_the_node_inputs_and_the_kitti_topics():
    namespace: dict = {}
    tree = ast.parse(LAUNCH.read_text())
    assignment = next(n for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "CAMERA_TOPICS")
    exec(compile(ast.Module([assignment], []), str(LAUNCH), "exec"), namespace)  # the plain dict literal only
    assert set(namespace["CAMERA_TOPICS"]) == {"left/image_rect", "left/camera_info", "right/image_rect",
                                               "right/camera_info"}
    assert all(t.startswith("/kitti/camera_gray_") for t in namespace["CAMERA_TOPICS"].values())
