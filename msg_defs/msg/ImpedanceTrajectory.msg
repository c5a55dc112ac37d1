# An impedance schedule for a variable-impedance controller, from the equilibrium-point model.
# A controller renders it as
#   tau(t) = stiffness (equilibrium - theta) - damping theta_dot + feedforward_torque
# (all arrays sampled at time_from_start, linear in between), with
#   feedforward_torque = I theta_ddot_planned - stiffness (equilibrium - theta_planned)
#                        + damping theta_dot_planned,
# so that equilibrium cancels: tau = I theta_ddot_planned - stiffness (theta - theta_planned)
# - damping (theta_dot - theta_dot_planned). The rendered spring's equilibrium is the planned
# theta(t) (trajectory_msgs/JointTrajectory on ~/joint_trajectory), not beta; its stiffness is
# sigma, the muscles' own stiffness, not the model's joint stiffness (the model's restoring
# torque comes from its reflex loop: 15 N*m/rad static at rest, none instantaneous).
# SI units and REP 103: angles in rad (0 = full extension, flexion positive), times in s.

std_msgs/Header header                          # stamp: the program's start (its t = 0); zero = on arrival
string joint_name                               # the joint (joint_states name), e.g. "elbow"
builtin_interfaces/Duration[] time_from_start   # sample times from the start, strictly increasing
float64[] equilibrium                           # the model's equilibrium trajectory beta(t) [rad] (cancelled by feedforward_torque in the rendering above)
float64[] stiffness                             # sigma = K_f + K_e, the muscles' own stiffness of eq. (3) [N*m/rad]: the rendering's spring about the planned theta
float64[] damping                               # joint damping B = viscosity_ratio * sigma [N*m*s/rad]
float64[] feedforward_torque                    # tau_ff [N*m]
float64 inertia                                 # forearm inertia the schedule was computed for [kg*m^2]
string model_hash                               # hash of the model parameters of the program (empty: unknown)
