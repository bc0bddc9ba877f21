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
  The ROS QoS of each topic still comes from the nodes: rmw_fastrtps starts from these
  default profiles and sets reliability, durability, history and depth on top.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="backhoe_dob_participant" is_default_profile="true">
      <rtps>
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
