# Parameters of the motor_program node (ros2 run elbow_motor_program motor_program_server
#   --ros-args --params-file config/motor_program.yaml). SI units; ranges in the descriptors.
motor_program:
  ros__parameters:
    joint_name: elbow     # the joint (joint_states name; programs carry it) (read-only)
    service_introspection: "off"  # off, metadata or contents: ~/plan/_service_event (read-only)
    # Table 1 of the paper
    m_f: 0.3              # flexor torque/stiffness ratio [rad]
    m_e: 0.3              # extensor torque/stiffness ratio [rad]
    tau_f: 0.05           # flexor activation time constant [s]
    tau_e: 0.05           # extensor activation time constant [s]
    tau_n: 0.029          # excitation time constant [s]
    kappa_f: 250.0        # flexor stiffness at full activation [N*m/rad]
    kappa_e: 250.0        # extensor stiffness at full activation [N*m/rad]
    inertia: 0.1          # forearm moment of inertia [kg*m^2]
    viscosity_ratio: 0.03 # B = viscosity_ratio * sigma [s]
    # Documented defaults for what the paper leaves open
    r_f: 1.0              # reciprocal-inhibition gain, flexor [1/rad]
    r_e: 1.0              # reciprocal-inhibition gain, extensor [1/rad]
    b_f: 0.0              # torque offset, flexor [N*m] (b_f = b_e: they cancel)
    b_e: 0.0              # torque offset, extensor [N*m]
    c_rest: 0.1           # resting co-activation of start and end postures [-]
    theta_min: 0.0        # joint range, constraint (9) [rad]
    theta_max: 2.792526803190927  # 160 deg [rad]
    # Planner
    intervals: 100        # transcription intervals
    tolerance: 1.0e-08    # IPOPT tol
    max_iterations: 1000  # IPOPT max_iter
    max_wall_time: 30.0   # IPOPT max_wall_time [s]
    warm_start: false     # warm-start from the last program on the same grid
    solver: ipopt         # NLP solver: ipopt or fatrop
    # Controller-facing outputs
    trajectory_point_spacing: 0.0  # ~/joint_trajectory and ~/impedance point spacing [s]; 0 = the program's grid
    heartbeat_rate: 10.0           # ~/heartbeat rate [Hz] (read-only)
    execute_ack_timeout: 1.0       # execute = true: wait this long for the plant's report [s]
    solver_pool: 0        # solver processes for concurrent requests; 0: in the node (read-only)
    library: ""           # program library file (HDF5, `elbow-motor-program library build`) (read-only)
