<?xml version="1.0" encoding="UTF-8"?>
<!--
  Loopback-only Fast DDS profile: one UDPv4 transport whitelisted to 127.0.0.1, builtin
  transports (incl. shared memory and the multicast default) off, 127.0.0.1 as the only
  metatraffic locator and initial peer, and a short participant lease.
  Use it with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (scripts/env.sh,
  ocm_bringup/dds.py): with LOCALHOST, rmw_fastrtps adds a shared-memory transport, a
  UDPv4 transport without whitelist and an any-address locator to this profile, and the
  node binds 0.0.0.0 and every interface. See docs/networking.md.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ocm_loopback_udp</transport_id>
        <type>UDPv4</type>
        <!-- Announcements go to the discovery ports of participant ids 0..N-1 on each
             initial peer. Fast DDS's default N = 4 lets two participants with ids >= 4
             (the 5th and 6th process of a graph) never find each other. -->
        <maxInitialPeersRange>32</maxInitialPeersRange>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="ocm_loopback_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>ocm_loopback_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <discovery_config>
            <!-- A participant that sends nothing for 2 s is dropped from the graph (Fast DDS
                 default: 20 s), so clients notice a killed server within a few seconds.
                 Each participant announces itself every 0.5 s to stay listed. -->
            <leaseDuration>
              <sec>2</sec>
            </leaseDuration>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
          <metatrafficUnicastLocatorList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
