<?xml version="1.0" encoding="UTF-8" ?>
<!--
  A Fast DDS profile for an rclpy (rmw_fastrtps_cpp) client of grasp_pose_gen on the same host:
  its participants talk UDP over 127.0.0.1 only (no shared memory, no other interface).

  Why: a RustDDS writer sizes its datagrams by the path MTU of the reader's locators. A reader
  reachable only on loopback (MTU 65536) gets service responses of up to about 64 KB in one
  DATA submessage; otherwise they are cut into DATA_FRAG submessages, whose inline QoS RustDDS
  0.15.1 writes with a stray byte that Fast DDS cannot parse (README, "The service").

  Use (rmw_fastrtps sets transports of its own when the discovery range is LOCALHOST, so give
  SUBNET; this profile keeps every packet on the host anyway):
    export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/params/fastdds_same_host.xml
    export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="grasp_pose_gen_same_host" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
