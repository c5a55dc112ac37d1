"""The ROS-free core: the paper's model, its parameters, the planner, verification, velocity
scaling and the plant simulator.

May import: the standard library, numpy, scipy, casadi, and other ``core`` modules only.
Never rclpy or any ROS message package, never another subpackage of elbow_motor_program.
"""
