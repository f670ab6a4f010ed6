<?xml version="1.0" encoding="UTF-8"?>
<!--
  Loopback-only Fast DDS profile: one UDPv4 transport whitelisted to 127.0.0.1, builtin
  transports (incl. shared memory and the multicast default) off, 127.0.0.1 as the only
  metatraffic locator and initial peer. With ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a
  per-run ROS_DOMAIN_ID nothing leaves this machine.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>ocm_loopback_udp</transport_id>
        <type>UDPv4</type>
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
