<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS settings for running the suite across two or more hosts (docs/deployment.md).
  Use it on every host: export FASTRTPS_DEFAULT_PROFILES_FILE=<this file>.

  Reliable writers repair a lost packet only after a reader asks for it, and a reader asks
  only when a heartbeat tells it what it missed.  Fast DDS sends a heartbeat every 3 s by
  default, so on a real link every lost packet (a dropped frame, a 0.5 s cut) stalled the
  reliable topics for up to 3 s: lockstep stopped for 3 s per loss, and realtime came back
  3.1 s after the link did.  With a 20 ms heartbeat it is back 0.1 s after the link
  (test/net, bench/bench_net.py).  UDPv4 only, as in fastdds_local.xml (whose comment says why: Fast DDS's shared-memory
  transport stopped a publisher for up to 1 s when a peer on the same host restarted).
  The ROS QoS of each topic (reliability, durability,
  history, depth) still comes from the nodes: rmw_fastrtps starts from this default profile
  and sets those on top.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>backhoe_dob_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="backhoe_dob_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>backhoe_dob_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <data_writer profile_name="backhoe_dob_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>20000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
