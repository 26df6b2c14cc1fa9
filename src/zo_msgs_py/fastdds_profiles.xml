<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of every node process (zo_msgs_py.environment.fastdds_profile).

  Two changes to Fast DDS's defaults. First, each participant's shared-memory port (the queue its
  listener takes incoming messages from) holds 4096 messages instead of 512. A port that is
  full drops what is pushed into it, silently, and a reliable writer repairs the loss only at
  its next periodic heartbeat, 3 s later. 61 agents as 63 processes overflowed the hub's and
  the field's ports: every writer's heartbeat to each of its readers is answered by an
  acknowledgement, and the hub's writers (61 poses to about 8 readers each, 61 range readings)
  draw about 550 of them at once. In a run of 200 iterations, 10 to 12 of them stood still
  for about 3 s each, half of the run; with this port none did (docs/ros_graph.md,
  "Discovery").

  Under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps adds its own shared-memory and
  UDP transports after these; this port is opened first, so it is the one the participant
  listens on.

  Second, mutation_tries: every process's first participant has id 0, so on one host the
  participants of a domain take the ports of ids 0, 1, 2, ... in the order they start: Fast
  DDS binds the next id's port while one is taken, up to mutation_tries times (100 by
  default, RTPSParticipantImpl::createReceiverResources). The 102nd process of a domain got
  no unicast port and was never discovered: 127 agents as 129 processes matched 99 agents,
  whatever the deadline. 300 leaves room for 301 processes; the ports of id 300 are
  7400 + 250 domain + 611 at most, below 65536 for every domain the launcher takes (1-101)
  and every domain up to 230 (test/system/test_participant_ports.py).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>zo_shm</transport_id>
        <type>SHM</type>
        <port_queue_capacity>4096</port_queue_capacity>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="zo_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <mutation_tries>300</mutation_tries>
        </builtin>
        <userTransports>
          <transport_id>zo_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
