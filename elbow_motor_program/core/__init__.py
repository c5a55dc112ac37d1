"""The ROS-free core: the paper's model, its parameters, the planner, verification, velocity
scaling, the plant simulator and program-library files.

May import: the standard library, numpy, scipy, casadi, h5py (library files), and other ``core``
modules only.
Never rclpy or any ROS message package, never another subpackage of elbow_motor_program.
"""
