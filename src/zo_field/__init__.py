"""The world and the tools around the agents.

Subpackages, each importing only those before it:

* :mod:`.world`: drifting fields, formation shapes, the scenario schema, the range sensor;
* :mod:`.sim`: the reference simulator and the numbers of a run;
* :mod:`.bag`: recording, reading and checking rosbag2 MCAP bags;
* :mod:`.analysis`: reports, figures, the paper's reproduction, ``zo-sim``/``zo-reproduce``;
* :mod:`.ros`: the field node and the hub (lockstep, range sensors, recording);
* :mod:`.launch`: ``zo-launch``, which starts them and the agents as separate processes.
"""

from zo_msgs_py.environment import scrub_sys_path

scrub_sys_path()  # before anything imports rclpy: a sourced system ROS must not shadow ours
