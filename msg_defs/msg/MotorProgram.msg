# A motor program for execution: the descending commands of the planner and the full planned
# state at every sample, stamped and identified.
# SI units and REP 103: angles in rad (0 = full extension, flexion positive), times in s.

uint8 MOVEMENT = 0       # a planned movement to a target (the first program of a goal, or a service answer)
uint8 REPLAN = 1         # a closed-loop replan from the measured state, spliced into the running program
uint8 STOP = 2           # a planned stop to rest (cancel, preemption by a stop, watchdog)
uint8 HOLD = 3           # a hold update of the closed loop (damped, with integral action)

std_msgs/Header header   # stamp: when t = 0 executes, on the plant clock (the joint_states stamps);
                         # required: a receiver refuses a zero stamp, one in the past beyond its
                         # tolerance and one too far ahead (so a late joiner never executes an old program)
string program_id        # unique id (32 hex digits); the plant's and the stimulator's reports name it
string supersedes        # program_id of the program it continues (a replan, stop or hold of the closed
                         # loop): refused if another program came in between; empty: replaces whatever runs
uint8 purpose            # one of the constants above
string joint_name        # the joint it moves (joint_states name), e.g. "elbow"
float64[] t              # sample times [s] from t = 0, strictly increasing
float64[] beta           # equilibrium angle beta(t) [rad], linear between samples
float64[] n              # descending excitation N(t) [-], N[k] held on [t_k, t_k+1) (last repeats)
float64[] theta          # planned joint angle [rad] at the samples
float64[] theta_dot      # planned joint velocity [rad/s]
float64[] a_f            # planned flexor activation [-] (eq. (5))
float64[] a_e            # planned extensor activation [-]
float64[] c              # planned co-activation [-] (eq. (7)); (theta, theta_dot, beta, a_f, a_e, c)
                         # at sample k is the planner's full state: no receiver re-integrates the plan
float64 cost             # J = integral of sigma * beta_dot^2 dt [N*m*rad/s] (0 for a hold)
string model_hash        # hash of the model parameters it was planned with (empty: unknown)
