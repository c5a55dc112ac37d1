# A motor program for execution: the descending commands of the planner, stamped.
# SI units and REP 103: angles in rad (0 = full extension, flexion positive), times in s.

std_msgs/Header header   # stamp: when t = 0 is to be executed, on the receiver's clock; zero = on arrival
string joint_name        # the joint it moves (joint_states name), e.g. "elbow"
float64[] t              # sample times [s] from t = 0, strictly increasing
float64[] beta           # equilibrium angle beta(t) [rad], linear between samples
float64[] n              # descending excitation N(t) [-], N[k] held on [t_k, t_k+1) (last repeats)
float64[] theta          # predicted joint angle [rad] at the samples (for monitors)
float64[] theta_dot      # predicted joint velocity [rad/s] at the samples
float64[] initial_state  # the planned state at t = 0 (theta, theta_dot, beta, a_f, a_e, c; SI);
                         # empty: rest at beta[0] (the boundary conditions (15))
float64 cost             # J = integral of sigma * beta_dot^2 dt [N*m*rad/s]
string model_hash        # hash of the model parameters it was planned with (empty: unknown)
