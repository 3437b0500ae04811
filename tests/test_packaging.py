"""The package installs the way a ROS user installs it: colcon build of an ament_python package
puts the console scripts where `ros2 run aeroact_ros <name>` looks, and the configs in share/."""
from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from configparser import ConfigParser
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ROS_DEPENDS = {"rclpy", "sensor_msgs", "geometry_msgs", "std_msgs", "nav_msgs", "diagnostic_msgs",
               "std_srvs", "rosgraph_msgs"}


def console_scripts() -> dict[str, str]:
    """name -> "module:function" from setup.py, without running setup()."""
    text = (ROOT / "setup.py").read_text()
    block = text[text.index('"console_scripts": ['):]
    block = block[:block.index("]")]
    pairs = [line.strip().strip('",') for line in block.splitlines()[1:] if "=" in line]
    return dict(tuple(part.strip() for part in pair.split("=", 1)) for pair in pairs)


def test_package_xml_is_format_3_with_the_ros_dependencies() -> None:
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "aeroact_ros"
    assert ROS_DEPENDS <= {e.text for e in root.findall("exec_depend")}
    assert "python3-pytest" in {e.text for e in root.findall("test_depend")}
    assert root.find("export/build_type").text == "ament_python"
    assert (ROOT / "resource" / "aeroact_ros").is_file()


def test_setup_cfg_installs_scripts_where_ros2_run_looks() -> None:
    cfg = ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    assert cfg["develop"]["script_dir"] == "$base/lib/aeroact_ros"
    assert cfg["install"]["install_scripts"] == "$base/lib/aeroact_ros"


def test_every_console_script_points_at_a_main() -> None:
    scripts = console_scripts()
    assert {"navigator", "sim_bridge", "airsim_bridge", "aeroact-bag", "aeroact-eval", "aeroact-train"} <= set(scripts)
    for name, target in scripts.items():
        module, func = target.split(":")
        assert callable(getattr(importlib.import_module(module), func)), name


def test_setup_does_not_require_the_ros_wheels() -> None:
    # An apt-installed ROS provides rclpy; a pip requirement on the wheels would shadow it.
    runtime = (ROOT / "requirements-runtime.txt").read_text()
    assert "ros-jazzy" not in runtime and "rclpy" not in runtime
    assert "torch==2.13.0" in (ROOT / "requirements-ros.txt").read_text()


@pytest.mark.timeout(240)
def test_colcon_build_installs_entry_points_and_configs(tmp_path: Path) -> None:
    colcon = shutil.which("colcon", path=str(Path(sys.executable).parent))
    assert colcon, "colcon is a dev requirement (requirements-dev.txt); run `make test` to install it"
    src = tmp_path / "src" / "aeroact_ros"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".venv", ".git", "runs", "data", "build",
                                                           "install", "log", "*.egg-info", "__pycache__"))
    done = subprocess.run([colcon, "build", "--packages-select", "aeroact_ros"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=220)
    assert done.returncode == 0, done.stdout + done.stderr
    install = tmp_path / "install" / "aeroact_ros"
    for name in console_scripts():
        script = install / "lib" / "aeroact_ros" / name
        assert script.is_file(), f"ros2 run aeroact_ros {name} would not find {script}"
    share = install / "share" / "aeroact_ros"
    assert (share / "package.xml").is_file()
    assert {"navigator.yaml", "sim_bridge.yaml", "airsim_bridge.yaml"} <= {p.name for p in (share / "config").iterdir()}
    index = install / "share" / "ament_index" / "resource_index" / "packages" / "aeroact_ros"
    assert index.is_file()
