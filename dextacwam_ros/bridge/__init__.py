"""ROS-free logic of the Zenoh bridge (dextacwam_ros/nodes/zenoh_bridge.py is the rclpy wiring).

- keys: ROS topic name <-> Zenoh key expression, as zenoh-bridge-ros2dds maps them
- routes: which topics cross, in which direction, with which QoS and codec
- codecs: lossless PNG / lossy JPEG transport of sensor_msgs/Image pixel data
- inbox: the per-key queues between the Zenoh receive threads and the publishing worker
- config: the node's parameters (one dataclass) and the Zenoh session configuration
"""
