# Parameters of the fes_stimulation node (ros2 run elbow_motor_program fes_stimulation
#   --ros-args --params-file config/fes_stimulation.yaml). SI units; ranges in the descriptors.
# The channels come from calibration_file (config/fes_calibration.yaml); each field is also a
# read-only parameter calibration.<channel>.<field> that overrides the file.
fes_stimulation:
  ros__parameters:
    joint_name: elbow          # the joint stimulated (read-only)
    calibration_file: ""       # YAML calibration; empty: the installed example (read-only)
    frequency: 40.0            # pulse rate [Hz] (read-only)
    ramp_down_time: 0.25       # every channel at zero within this time of a stop [s] (read-only)
    hold_after_end: 0.0        # final posture pulses after a program, then ramp; 0: until told otherwise [s] (read-only)
    watchdog_timeout: 0.5      # ramp after this silence of motor_program/heartbeat [s] (read-only)
    max_start_delay: 0.1       # a program whose t = 0 is older at arrival is stale [s] (read-only)
    max_start_ahead: 5.0       # a program whose t = 0 lies further ahead is refused [s] (read-only)
    max_lateness: 0.1          # ramp when a pulse is this late [s] (read-only)
    drive_design: matched      # pulse drives: matched (follow the plan in the model) or period_mean (read-only)
    conversion: process        # where programs are converted while others are stimulated: process, thread or executor (read-only)
    armed: false               # start armed; otherwise nothing is stimulated before ~/arm data: true (read-only)
    publish_lead: 0.0          # send pulses this early (stamp = instant): > 0 for receivers acting at the stamp [s] (read-only)
    # the model, to derive the muscle drives of a program (Table 1 and documented defaults)
    m_f: 0.3              # flexor torque/stiffness ratio [rad]
    m_e: 0.3              # extensor torque/stiffness ratio [rad]
    tau_f: 0.05           # flexor activation time constant [s]
    tau_e: 0.05           # extensor activation time constant [s]
    tau_n: 0.029          # excitation time constant [s]
    kappa_f: 250.0        # flexor stiffness at full activation [N*m/rad]
    kappa_e: 250.0        # extensor stiffness at full activation [N*m/rad]
    inertia: 0.1          # forearm moment of inertia [kg*m^2]
    viscosity_ratio: 0.03 # B = viscosity_ratio * sigma [s]
    r_f: 1.0              # reciprocal-inhibition gain, flexor [1/rad]
    r_e: 1.0              # reciprocal-inhibition gain, extensor [1/rad]
    b_f: 0.0              # torque offset, flexor [N*m] (b_f = b_e: they cancel)
    b_e: 0.0              # torque offset, extensor [N*m]
    c_rest: 0.1           # resting co-activation of start and end postures [-]
    theta_min: 0.0        # joint range, constraint (9) [rad]
    theta_max: 2.792526803190927  # 160 deg [rad]
