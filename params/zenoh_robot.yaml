# Zenoh session of the robot-side bridge (zenoh_bridge side: robot): a peer listening for the
# GPU side on TCP port 7447. Explicit endpoints, no multicast scouting. Any Zenoh config key may be
# added (https://zenoh.io/docs/manual/configuration/); unknown keys are refused at start.
mode: peer
listen:
  endpoints: ["tcp/0.0.0.0:7447"]
scouting:
  multicast:
    enabled: false
transport:
  link:
    tx:
      lease: 3000      # ms: the peer's liveliness token is dropped ~3 s after its link dies (default 10 s)
      keep_alive: 4
