<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of every node process (zo_msgs_py.environment.fastdds_profile).

  One change to Fast DDS's defaults: each participant's shared-memory port (the queue its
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
        <userTransports>
          <transport_id>zo_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
