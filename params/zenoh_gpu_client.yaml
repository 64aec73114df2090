# GPU-side bridge as a Zenoh client of a router (zenohd, or a zenoh-bridge-ros2dds in router mode)
# that the robot-side bridge also reaches: all traffic goes through the router.
mode: client
connect:
  endpoints: ["tcp/zenoh-router.local:7447"]
scouting:
  multicast:
    enabled: false
