<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of `cdpr run` (issue 17): every participant talks over the loopback interface
     only (UDPv4 bound to 127.0.0.1, plus shared memory), discovery by unicast to 127.0.0.1: no
     socket on another interface, no multicast. Multi-host runs opt out (cdpr run network subnet,
     or their own FASTRTPS_DEFAULT_PROFILES_FILE, as tests/test_two_hosts.py does). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>cdpr_loopback_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
      <!-- discovery probes the ports of participant ids 0..31 on 127.0.0.1 (default 4: the fifth
           and later participants of a run would not find each other) -->
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>cdpr_shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="cdpr_loopback" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>cdpr_loopback_udp</transport_id>
        <transport_id>cdpr_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
    </rtps>
  </participant>
</profiles>
