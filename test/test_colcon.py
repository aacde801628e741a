"""The package builds with colcon as an ament_python package, so `ros2 run yolopoint_ros vo_node` finds it."""

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COLCON = Path(sys.executable).with_name("colcon")


def _copy_tracked_files(dest: Path) -> None:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, check=True, capture_output=True).stdout
    for rel in filter(None, files.decode().split("\0")):
        if (REPO / rel).is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, dest / rel)


def test_colcon_build_installs_executables_and_ament_index(tmp_path):
    _copy_tracked_files(tmp_path / "src" / "yolopoint_ros")
    build = subprocess.run([str(COLCON), "build"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    install = tmp_path / "install" / "yolopoint_ros"
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "yolopoint_ros").is_file()
    assert (install / "share" / "yolopoint_ros" / "package.xml").is_file()
    assert (install / "share" / "yolopoint_ros" / "config" / "vo.yaml").is_file()
    assert (install / "share" / "yolopoint_ros" / "launch" / "kitti_replay.launch.py").is_file()
    for name in ("vo_node", "bag_player", "kitti_to_bag", "vo_offline", "kitti_eval"):
        assert os.access(install / "lib" / "yolopoint_ros" / name, os.X_OK), name

    # What `source install/setup.bash` does for Python, with `-S` so this venv's editable install of the
    # source tree cannot win over the installed copy.
    python_dir = f"python{sysconfig.get_python_version()}"
    site = [str(install / "lib" / python_dir / "site-packages"), sysconfig.get_paths()["purelib"]]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(site))
    where = subprocess.run([sys.executable, "-S", "-c", "import yolopoint_ros; print(yolopoint_ros.__file__)"],
                           env=env, cwd=tmp_path, capture_output=True, text=True, check=True).stdout
    assert where.startswith(str(install)), where
    bundled = Path(where.strip()).parent / "weights" / "YOLOPointN_synth.pth.tar"  # the default model is installed
    assert bundled.is_file() and bundled.stat().st_size > 1_000_000
    result = subprocess.run([sys.executable, "-S", str(install / "lib" / "yolopoint_ros" / "vo_node"), "--help"],
                            env=env, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "usage" in result.stdout.lower() and "trajectory_file" in result.stdout
