<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS settings the suite's own processes use on one host (docs/ros2.md, "Discovery and
  the Fast DDS profile").  Every node, `backhoe-dob run` and the other commands point
  FASTRTPS_DEFAULT_PROFILES_FILE here when it is not set already; set it (to another file,
  or to this one's sibling fastdds_across_hosts.xml across machines) to choose otherwise.

  * Participant announcements every 0.25 s instead of 3 s.  With discovery limited to
    localhost, Fast DDS sends its first announcements to the ports of participants 0-3 only
    (its default initial-peers range is 4).  A graph has five or more participants (four
    nodes and `run`'s recorder), and the fifth learned of the others only at their next
    periodic announcement: `run` waited 2.5 s for the observer's topics to match, every
    time (a one-second `backhoe-dob run`: matched after 3.6 s, with this file 1.1 s).
  * Heartbeats of reliable writers every 100 ms instead of 3 s.  A writer learns that its
    readers have everything only from their answer to a heartbeat, so the plant, which waits
    for its readers' acknowledgement before it exits (nothing may be lost from a bag),
    waited up to 3 s for that (2.2 s measured; with this file 0.2 s).
  * UDPv4 only, without Fast DDS's shared-memory transport.  That transport checks a port's
    health when a process opens it and holds the port meanwhile, up to
    healthy_check_timeout_ms (1 s) and about a third of it on a healthy port
    (eProsima/Fast-DDS#6535); rclpy publishes synchronously, so a publisher writing to that
    port waits, GIL held.  When `run` restarted a SIGKILLed observer, the plant's
    joint_states publish stopped the plant in 6 of 9 runs, for 1.01-1.07 s (3) or
    0.28-0.35 s (3) (bench/bench_run.py's kill row, 1 kHz, load 3-8, other ROS tests
    beside it; a stack dump caught the plant's main thread in rclpy's publish); over UDP
    the longest stretch without a command was 8-19 periods in 5 of 5.  Fast DDS's
    asynchronous publishing does not help (338 periods in 1 of 4: its send thread holds
    the writer).  The loop's messages are a few hundred bytes: lockstep ran
    at 0.96x (four processes) and 1.06x (composed) the shared-memory speed in the same
    rounds, inside their spread.  With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps
    adds its own shared-memory and UDP transports to a profile's, so the suite uses its
    sibling fastdds_loopback.xml instead there (docs/ros2.md).
  The ROS QoS of each topic still comes from the nodes: rmw_fastrtps starts from these
  default profiles and sets reliability, durability, history and depth on top.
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
        <builtin>
          <discovery_config>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>250000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_writer profile_name="backhoe_dob_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
