# Zenoh session of the GPU-side bridge (zenoh_bridge side: gpu): a peer that connects to the robot
# PC. Replace the host (or pass --zenoh-connect tcp/<robot-ip>:7447 to dextacwam-stack).
mode: peer
connect:
  endpoints: ["tcp/robot-pc.local:7447"]
scouting:
  multicast:
    enabled: false
transport:
  link:
    tx:
      lease: 3000
      keep_alive: 4
