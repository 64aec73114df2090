<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for dextacwam_ros (set by the bring-up and the tests via FASTDDS_DEFAULT_PROFILES_FILE).
     Why: a replayed frame is ~1.5 MB on 29 topics. With the default 512 KB shared-memory segment
     (and with the builtin LARGE_DATA mode) such bursts overflow the transport; reliable samples of small
     topics (/joint_states, EE poses) were then repaired only at the next heartbeat, arriving up to ~1 s
     late (p95 ~950 ms measured here). A 16 MB segment, 8 MB UDP buffers and a 50 ms heartbeat brought
     /joint_states delivery to p50 4 ms / p95 19 ms in the same replay. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>dextacwam_shm</transport_id>
        <type>SHM</type>
        <segment_size>16777216</segment_size>
        <port_queue_capacity>4096</port_queue_capacity>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>dextacwam_udp</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>8388608</sendBufferSize>
        <receiveBufferSize>8388608</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="dextacwam_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>dextacwam_shm</transport_id>
          <transport_id>dextacwam_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <data_writer profile_name="dextacwam_writer" is_default_profile="true">
      <times>
        <heartbeat_period><sec>0</sec><nanosec>50000000</nanosec></heartbeat_period>
      </times>
    </data_writer>
  </profiles>
</dds>
