"""The ROS 2 layer: the nodes (motor_program, spinal_plant, recorder, bag player), their QoS,
parameter declarations, message conversions and the one entry point ``run_node``.

Nodes only convert messages, declare parameters and call the core. May import: ``core``,
``recording``, rclpy and message packages. Never ``reproduction`` or ``apps``.
"""
