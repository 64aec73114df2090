"""dextacwam_ros: run DexTacWAM on a bimanual robot through ROS 2 in real time."""

__version__ = "0.1.0"
