"""Interoperability: runs out as ROS 2 bags (``rosbag``), recorded bags through the step API
(``replay``). Both need the optional extra ``[ros]`` (the pure-Python ``rosbags`` library)."""
