<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of every node process (zo_msgs_py.environment.fastdds_profile).

  Four changes to Fast DDS's defaults. First, each participant's shared-memory port (the
  queue its listener takes incoming messages from) holds 4096 messages instead of 512. A
  port that is full drops what is pushed into it, silently, and a reliable writer repairs
  the loss only at its next periodic heartbeat (3 s later by default; see the third). 61
  agents as 63 processes overflowed the hub's and the field's ports: every writer's
  heartbeat to each of its readers is answered by an acknowledgement, and the hub's writers
  (61 poses to about 8 readers each, 61 range readings) draw about 550 of them at once. In a
  run of 200 iterations, 10 to 12 of them stood still for about 3 s each, half of the run;
  with this port none did (docs/ros_graph.md, "Discovery").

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

  Third, heartbeatPeriod (every writer: the default data_writer profile): 0.5 s, not Fast
  DDS's 3 s. A reliable writer repairs a lost sample when the reader asks for it, and a
  reader asks when it sees a gap (a later sample) or hears a heartbeat. In lockstep no later
  sample comes: each pose, reading and command of an iteration is the last its writer sends
  until the iteration ends, and the iteration waits for it. So one lost sample stood the run
  still until the writer's next periodic heartbeat, up to 3 s: longer than an agent's 2 s
  neighbour timeout, after which the agent acts without that neighbour and the run leaves
  the simulator's path. Measured (2026-12-23; a burst past a stopped reader's port, then
  silence, test/system/test_shm_port.py): the writer's last 100 messages came 1.20-2.17 s
  after the reader had taken the rest with 3 s (7 of 7), 0.02 s with 0.5 s (8 of 8), over
  shared memory and UDP alike. Cost, alternating runs: the 9-process default run of 1000
  iterations 270 it/s against 268 with 3 s (4 each); 61 agents as 63 forked processes
  over UDP 13.4 it/s against 13.9 (6 each of 200 iterations, spreads 12.6-14.6 against
  13.2-14.8; about 3% more CPU), the price of a lost message repaired well within the
  neighbour timeout.

  Fourth, disable_heartbeat_piggyback (every writer): no heartbeat added to a sample. Fast
  DDS 2.14 adds one to each sample a reliable writer sends while its history is full, as a
  transient local writer's stays (the lockstep's inputs with catch-up, on from 16 node
  processes), and every reader answers each with an ACKNACK: a datagram back for every
  delivery (fastdds_udp.xml, which turns it off too, has the counts). Only the periodic
  heartbeat above can reveal a lost lockstep sample, so nothing is lost by it. 19 agents as
  21 forked processes over shared memory with catch-up, 600 iterations, alternating
  (2026-12-23): 55.0, 80.1 and 74.6 it/s against 39.3, 68.3 and 68.2, CPU over the nodes
  20.8, 13.8 and 15.4 s against 29.3, 17.2 and 16.8. The 9-process default run (volatile
  inputs, whose histories do not fill) showed no difference in 4 rounds (213 against 221
  it/s, medians).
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
