"""ament_python package: `colcon build` installs lib/dextacwam_ros/<node>; pip installs console scripts."""

import runpy
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "dextacwam_ros"

# Every executable comes from the node table (dextacwam_ros/stack.py, standard library only):
# `ros2 run dextacwam_ros <name>` in a workspace, and a console script of the same name in a venv.
_stack = runpy.run_path(str(Path(__file__).resolve().parent / PACKAGE / "stack.py"))
CONSOLE = _stack["console_scripts"]()

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "msg_adapters", "msg_adapters.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/params", glob("params/*.yaml") + glob("params/*.xml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/bags/demo", glob("bags/demo/*")),
        (f"share/{PACKAGE}/models", glob("models/*.safetensors") + glob("models/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="dextacwam_ros developers",
    maintainer_email="dextacwam-ros@users.noreply.github.com",
    description="Real-time ROS 2 stack for the DexTacWAM visuo-tactile world-action model",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={"console_scripts": CONSOLE},
)
