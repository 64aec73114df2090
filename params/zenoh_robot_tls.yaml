# Robot-side bridge over TLS with user/password authentication: it listens on tls/...:7447 with
# its certificate and key, and accepts only the user/password pairs of the dictionary file
# (one `user:password` per line). Use absolute paths; docs/remote.md shows how to make the files.
mode: peer
listen:
  endpoints: ["tls/0.0.0.0:7447"]
scouting:
  multicast:
    enabled: false
transport:
  link:
    tls:
      listen_private_key: /etc/dextacwam/zenoh/robot.key
      listen_certificate: /etc/dextacwam/zenoh/robot.pem
    tx:
      lease: 3000
      keep_alive: 4
  auth:
    usrpwd:
      user: robot
      password: change-me-robot
      dictionary_file: /etc/dextacwam/zenoh/credentials.txt
