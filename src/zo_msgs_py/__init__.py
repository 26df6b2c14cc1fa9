"""The interface of the system: topic names, QoS profiles, message types and converters.

Only common_interfaces types are used, so `ros2 topic echo`, `ros2 bag play`, Foxglove and
rosbags' built-in Jazzy typestore read every topic without this project's code.
"""
