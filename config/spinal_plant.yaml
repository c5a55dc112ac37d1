# Parameters of the spinal_plant node (ros2 run elbow_motor_program spinal_plant
#   --ros-args --params-file config/spinal_plant.yaml). SI units; ranges in the descriptors.
spinal_plant:
  ros__parameters:
    joint_name: elbow     # the joint (joint_states name; programs carry it) (read-only)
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
    c_rest: 0.1           # resting co-activation, the holding posture's N [-]
    theta_min: 0.0        # joint range, constraint (9) [rad]; end stop
    theta_max: 2.792526803190927  # 160 deg [rad]; end stop
    # Plant
    initial_position: 1.3962634015954636  # rest posture at start-up, 80 deg [rad] (read-only)
    integration_step: 0.001     # fixed RK4 step [s]
    end_stop_stiffness: 5000.0  # end-stop stiffness [N*m/rad]
    end_stop_damping: 40.0      # end-stop damping [N*m*s/rad]
    command_timeout: 0.1        # watchdog on ~/descending_command [s]
    program_start_tolerance: 0.08726646259971647  # refuse a program whose beta[0] is farther than 5 deg from the joint [rad]
    max_beta_rate: 300.0        # refuse programs and streamed commands faster than this [rad/s]
    max_start_delay: 0.05       # refuse a program whose t = 0 lies further in the past at its arrival [s]
    max_start_lead: 2.0         # refuse a program whose t = 0 lies further ahead [s]
    push_torque: 0.0            # external push [N*m], flexion positive
    push_delay: 0.0             # the armed push starts this long after the next program's t = 0 [s]
    push_duration: 0.0          # > 0 arms one push of this duration [s]
    allow_unstable_rest: false  # true: accept parameters whose rest posture oscillates (logged as an error)
    # Timing
    publish_rate: 200.0           # ticks (integrate + publish) per second [Hz] (read-only)
    simulated_time_per_tick: 0.0  # 0: follow the clock (real time); > 0: fixed simulated time per tick [s] (read-only)
    # Muscles (FES round trip)
    muscles: spinal             # 'spinal': u_f, u_e of eq. (6) from programs; 'stimulated': from fes_stimulation/command (read-only)
    calibration_file: ""        # stimulated muscles: the stimulator's calibration (empty: config/fes_calibration.yaml installed) (read-only)
