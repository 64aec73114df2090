"""ament_python package: `colcon build` installs lib/dextacwam_ros/<node>; pip installs console scripts."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "dextacwam_ros"

# Every executable: ros2 run dextacwam_ros <name>  (and a console script of the same name).
NODES = {
    "camera_node": "dextacwam_ros.nodes.camera_node:main",
    "tactile_node": "dextacwam_ros.nodes.tactile_node:main",
    "compressor_node": "dextacwam_ros.nodes.compressor_node:main",
    "inference_node": "dextacwam_ros.nodes.inference_node:main",
    "executor_node": "dextacwam_ros.nodes.executor_node:main",
    "bag_replay": "dextacwam_ros.nodes.bag_replay:main",
    "bringup": "dextacwam_ros.bringup:main",
    "make_bag": "dextacwam_ros.recorder.cli:main",
}
CONSOLE = [f"{name} = {target}" for name, target in NODES.items()] + [
    "dextacwam-stack = dextacwam_ros.bringup:main",
    "dextacwam-make-bag = dextacwam_ros.recorder.cli:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "msg_adapters", "msg_adapters.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/params", glob("params/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        (f"share/{PACKAGE}/bags/demo", glob("bags/demo/*")),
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
