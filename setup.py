"""ament_python package for aeroact_ros; also installable with plain pip.

The ros-jazzy-* wheels are deliberately *not* in install_requires: on a machine with
an apt-installed ROS they would shadow the system rclpy. The pip-only path installs
them from requirements.txt (see the Makefile).
"""
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup


def _requirements(name: str) -> list[str]:
    lines = (Path(__file__).parent / name).read_text().splitlines()
    return [line.strip() for line in lines if line.strip() and not line.startswith("#")]


package_name = "aeroact_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=["aeroact_ros*", "msg_adapters*", "sim_bridge*"]),
    package_data={"aeroact_ros": ["policy/embedded/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.json")),
    ],
    install_requires=_requirements("requirements-runtime.txt"),
    # `pip install .[airsim]`: the AirSim bridge speaks msgpack-RPC itself (sim_bridge/airsim_rpc.py).
    extras_require={"airsim": ["msgpack>=1.0"]},
    zip_safe=True,
    maintainer="aeroact_ros developers",
    maintainer_email="aeroact-ros@example.com",
    description="Vision-language UAV navigation (AeroAct) as a ROS 2 Jazzy package.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "navigator = aeroact_ros.navigator:main",
            "sim_bridge = sim_bridge.node:main",
            "airsim_bridge = sim_bridge.airsim_bridge:main",
            "aeroact-bag = aeroact_ros.bag:main",
            "aeroact-sim-export = sim_bridge.export:main",
            "aeroact-sim-plot = sim_bridge.plot:main",
            "aeroact-train = aeroact_ros.training.train:main",
            "aeroact-eval = aeroact_ros.training.evaluate:main",
        ],
    },
)
