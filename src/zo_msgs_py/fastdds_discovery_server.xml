<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the run's discovery server (zo-launch discovery "server",
  zo_field.launch.discovery; fast-discovery-server -x). The command line gives its address
  and port; this profile makes it a server (with the GUID prefix of server id 0, which
  ROS_DISCOVERY_SERVER's first entry names) and gives its UDP sockets 4 MiB buffers.

  Every client sends its discovery traffic to this one socket. With Linux's default buffer
  (212992 bytes) it dropped 15,000 to 28,000 datagrams in a start of 61 agents as 63 forked
  processes (ss -uam, 2026-12-21), each repaired only at its sender's next heartbeat; with
  this profile the whole host's UDP counters showed 1,599 and 0 receive-buffer drops in the
  next two such starts. The kernel caps the request at net.core.rmem_max.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>zo_server_udp</transport_id>
        <type>UDPv4</type>
        <receiveBufferSize>4194304</receiveBufferSize>
        <sendBufferSize>4194304</sendBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="zo_discovery_server" is_default_profile="true">
      <rtps>
        <prefix>44.53.00.5f.45.50.52.4f.53.49.4d.41</prefix>
        <builtin>
          <discovery_config>
            <discoveryProtocol>SERVER</discoveryProtocol>
          </discovery_config>
        </builtin>
        <userTransports>
          <transport_id>zo_server_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
