"""rosbag2 MCAP bags: the crash-safe recorder, reading a bag back into arrays, ``zo-bag``,
``zo-verify`` and ``zo-replay``."""
