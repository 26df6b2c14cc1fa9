<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the node processes of a large run (zo-launch transport "udp", the
  default from 16 node processes with a discovery server:
  zo_msgs_py.environment.fastdds_profile).

  Topic data goes over UDP on 127.0.0.1 instead of shared memory: the participant offers
  only this unicast locator for user data, so no peer sends it through a shared-memory
  port. Fast DDS 2.14's shared-memory transport fails under the load of about 60 processes
  starting on 2 cores (eProsima/Fast-DDS#6485: a participant deadlocked in port recovery; a
  port re-created under a live listener, which then hears nothing; docs/ros_graph.md). Over
  UDP none of that exists. Measured (2026-12-21, 61 agents as 63 forked processes with a
  discovery server, 40 iterations): with shared memory 1 of 3 starts failed and the other two
  needed 2 and 3 stalled nodes restarted; over UDP 6 of 6 started with none. UDP costs more
  system time per message: in the 9-process default run about 10% more CPU in all (two
  alternating runs of 2000 iterations each), which is why small runs keep shared memory.

  The sockets ask for 4 MiB buffers: Linux's default (212992 bytes) held too few of the
  bursts of 61 agents' messages, and a datagram dropped is repaired only at the writer's
  next heartbeat. The kernel caps the request at net.core.rmem_max / wmem_max (4 MiB here;
  Fast DDS then uses what it got). Under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps
  adds its own shared-memory and UDP transports after this one; this one, first, opens the
  participant's ports.

  mutation_tries: every process's first participant has id 0, so on one host the
  participants of a domain take the ports of ids 0, 1, 2, ... in the order they start: Fast
  DDS binds the next id's port while one is taken, up to mutation_tries times (100 by
  default, RTPSParticipantImpl::createReceiverResources). The 102nd process of a domain got
  no unicast port and was never discovered: 127 agents as 129 processes matched 99 agents,
  whatever the deadline. 300 leaves room for 301 processes; the ports of id 300 are
  7400 + 250 domain + 611 at most, below 65536 for every domain the launcher takes (1-101)
  and every domain up to 230 (test/system/test_participant_ports.py).

  heartbeatPeriod (every writer: the default data_writer profile): 0.5 s, not Fast DDS's
  3 s, as in fastdds_profiles.xml, which says why and what it costs: over UDP a dropped
  datagram at the end of a lockstep iteration is repaired only at that heartbeat too
  (test/system/test_shm_port.py covers both profiles).

  disable_heartbeat_piggyback (every writer, as in fastdds_profiles.xml): Fast DDS 2.14
  adds a heartbeat to every sample a reliable writer sends while its history is full
  (StatefulWriter::send_heartbeat_piggyback_nts_), and every reader answers each with an ACKNACK
  datagram of its own. A volatile writer drops the samples its readers have acknowledged,
  so its history rarely fills; a transient local one keeps its last 64 (the lockstep's
  inputs in a run with catch-up, zo_msgs_py.qos.LOCKSTEP_INPUTS, the default from 16 node
  processes, as this profile is), full from the 64th sample on. In a lockstep iteration
  of 100 ms (61 agents as 63 processes) that was one ACKNACK per delivery: on
  127.0.0.1, 9,654 samples/s came with 10,395 heartbeats and 10,565 ACKNACKs (a raw
  socket counting RTPS submessages, 8 s of a run, 2026-12-23); without piggybacks 12,958
  samples/s with 3,012 and 2,792 (the periodic heartbeats alone). The lockstep loses
  nothing by it: each writer sends one sample per iteration and waits, so a piggyback
  never came before the periodic heartbeat could repair a loss. 61 agents as 63 forked
  processes, 200 iterations, alternating with this profile without it (2026-12-23):
  14.2 and 13.2 it/s against 12.6 and 11.3, CPU over every node 27.3 and 29.6 s against
  31.1 and 34.5 s (test/system/test_shm_port.py: a transient local writer's receive
  threads wake 21-27 times over 150 samples to 3 readers, 290-321 with piggybacks).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>zo_udp</transport_id>
        <type>UDPv4</type>
        <receiveBufferSize>4194304</receiveBufferSize>
        <sendBufferSize>4194304</sendBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="zo_participant_udp" is_default_profile="true">
      <rtps>
        <builtin>
          <mutation_tries>300</mutation_tries>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
        <userTransports>
          <transport_id>zo_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <!-- Every writer: a periodic heartbeat every 0.5 s instead of 3 s, and none added to
         its samples (see above). -->
    <data_writer profile_name="zo_writer" is_default_profile="true">
      <qos>
        <disable_heartbeat_piggyback>true</disable_heartbeat_piggyback>
      </qos>
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>500000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
