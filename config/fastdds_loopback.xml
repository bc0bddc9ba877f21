<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The suite's one-host profile (fastdds_local.xml, whose comment says why each setting) for
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.  In that range rmw_fastrtps adds a shared-memory
  and a UDP transport to whatever a profile sets, so the suite's processes start ROS with
  the range SYSTEM_DEFAULT (rmw then leaves the transports to the profile) and this file,
  which does what rmw's LOCALHOST does, on UDP alone: the UDP transport on 127.0.0.1 only,
  up to 32 participants probed, 127.0.0.1 as the initial peer, no multicast (the empty
  unicast locator keeps Fast DDS from adding its multicast one).
  backhoe_dob.nodes.ros_util.use_suite_dds_profile chooses between the two; a test keeps
  this file equal to fastdds_local.xml but for these settings.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>backhoe_dob_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="backhoe_dob_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>backhoe_dob_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator/>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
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
