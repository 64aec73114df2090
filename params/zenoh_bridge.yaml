# ROS 2 parameters of the Zenoh bridge (dextacwam_ros/nodes/zenoh_bridge.py, docs/remote.md).
# `dextacwam-stack --split robot|gpu` passes this file to the bridge and sets side, peer and
# zenoh_config for its side. The `stack` routes (from params/layout.yaml) are one table for both
# sides: the robot's ingested images, joint states and EE poses go to the GPU side; chunks,
# latency and diagnostics come back. Both sides must use the same routes, namespace and image_codec.
# The section is `/**` (this file goes to the bridge process only): the bring-up names each side's
# bridge zenoh_bridge_<side>, so the robot side's monitor tells the two apart.
/**:
  ros__parameters:
    side: robot
    peer: gpu
    zenoh_config: params/zenoh_robot.yaml
    namespace: /
    routes: [stack]
    image_codec: raw        # raw: CDR as is (lossless, most bytes); compressed: PNG tactile (lossless), JPEG cameras
    jpeg_quality: 90
    png_level: 1
