<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (2.x) profile for a graph that stays on this host: every socket on 127.0.0.1.

  rmw_fastrtps realises ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST with unicast discovery to
  127.0.0.1, but through a UDPv4 transport without an interface list, so each participant still
  binds sockets on 0.0.0.0 and on every external address. The launcher and the topic tool load
  this file instead (FASTRTPS_DEFAULT_PROFILES_FILE, with the range set to SYSTEM_DEFAULT so that
  the rmw leaves the transports alone) and it does the same unicast discovery on loopback only.
  docs/launcher.md, "Isolation", says when it is used and how a multi-host setup turns it off.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>sil_loopback_udp</transport_id>
        <type>UDPv4</type>
        <!-- As many participants per host as the rmw's LOCALHOST setting finds. -->
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <!-- Large messages (camera images) between processes of this host. -->
        <transport_id>sil_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="sil_localhost" is_default_profile="true">
      <rtps>
        <builtin>
          <!-- A unicast locator here keeps Fast DDS from adding its multicast one. -->
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <!-- No port: every well-known participant port of the domain on this host. -->
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <userTransports>
          <transport_id>sil_loopback_udp</transport_id>
          <transport_id>sil_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
