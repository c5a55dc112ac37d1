# An impedance schedule for a variable-impedance controller: what the equilibrium-point model
# prescribes. A controller renders it as
#   tau(t) = stiffness (equilibrium - theta) - damping theta_dot + feedforward_torque
# (all arrays sampled at time_from_start, linear in between); feedforward_torque is chosen so
# that the planned movement is reproduced exactly on the rigid forearm of inertia I:
#   feedforward_torque = I theta_ddot_planned - stiffness (equilibrium - theta_planned)
#                        + damping theta_dot_planned.
# SI units and REP 103: angles in rad (0 = full extension, flexion positive), times in s.

std_msgs/Header header                          # stamp: the program's start (its t = 0); zero = on arrival
string joint_name                               # the joint (joint_states name), e.g. "elbow"
builtin_interfaces/Duration[] time_from_start   # sample times from the start, strictly increasing
float64[] equilibrium                           # equilibrium angle beta(t) [rad]
float64[] stiffness                             # joint stiffness sigma = K_f + K_e [N*m/rad]
float64[] damping                               # joint damping B = viscosity_ratio * sigma [N*m*s/rad]
float64[] feedforward_torque                    # tau_ff [N*m]
float64 inertia                                 # forearm inertia the schedule was computed for [kg*m^2]
string model_hash                               # hash of the model parameters of the program (empty: unknown)
