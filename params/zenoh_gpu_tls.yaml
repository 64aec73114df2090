# GPU-side bridge over TLS with user/password authentication: it checks the robot's certificate
# against the CA (root_ca_certificate; the name in the endpoint must match the certificate) and
# logs in with a user/password pair from the robot's dictionary file.
mode: peer
connect:
  endpoints: ["tls/robot-pc.local:7447"]
scouting:
  multicast:
    enabled: false
transport:
  link:
    tls:
      root_ca_certificate: /etc/dextacwam/zenoh/ca.pem
    tx:
      lease: 3000
      keep_alive: 4
  auth:
    usrpwd:
      user: gpu
      password: change-me-gpu
