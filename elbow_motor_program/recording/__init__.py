"""Recording without ROS: rosbag2/MCAP bags (writer, tolerant reader, recovery), decoding,
export to CSV and figures, and offline replay of a recorded run in the plant simulator.

May import: ``core``, ``plotting``, the mcap/rosbags/yaml libraries. Never rclpy (the recorder
and the live bag player are nodes in ``ros``).
"""
