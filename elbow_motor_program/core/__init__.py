"""The ROS-free core, in four rooms, each using only the ones before it: ``model`` (the paper's
equations and parameters), ``planning`` (the OCP, scaling, verification, program libraries, the
one planning service), ``execution`` (plant and closed loop), ``outputs`` (joint trajectory,
impedance, stimulation); ``names``, ``arrays`` and ``errors`` serve them all.

May import: the standard library, numpy, scipy, casadi, h5py (library files), and other ``core``
modules only, each room the rooms below it (``tests/test_architecture.py``).
Never rclpy or any ROS message package, never another subpackage of elbow_motor_program.
"""
