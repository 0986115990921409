<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of the short-lived graph listings (`cdpr node list`), used in place of
     ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (cdpr_common.isolation.wide_localhost_environment).
     It is what rmw_fastrtps builds for LOCALHOST (UDPv4 and shared memory, no multicast, discovery
     by unicast to 127.0.0.1) except the number of participant ports probed on 127.0.0.1: 120
     instead of rmw_fastrtps's fixed 32. A participant of id 32 or more on the host (the 33rd of a
     domain) is reached only by those it announces itself to, ids 0..31; a fresh listing of id 32
     or more would never discover it (measured: docs/notes/s7-exit.md). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>cdpr_wide_udp</transport_id>
      <type>UDPv4</type>
      <maxInitialPeersRange>120</maxInitialPeersRange>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>cdpr_wide_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="cdpr_localhost_wide" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>cdpr_wide_udp</transport_id>
        <transport_id>cdpr_wide_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <!-- a unicast metatraffic locator (any address, default port): no multicast listening -->
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>0.0.0.0</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
