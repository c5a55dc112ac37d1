# Calibration of a two-channel stimulator for the elbow (fes_stimulation node:
#   --ros-args -p calibration_file:=config/fes_calibration.yaml; CLI: stimulation --calibration).
# One channel per muscle. SI units: pulse widths in s, currents in A.
# modulation: the quantity the recruitment curve is over (pulse_width or current); the other one
# is fixed (current or pulse_width). threshold / saturation: where recruitment starts / is full
# (measure them on the subject: the smallest pulse that twitches, the one beyond which the torque
# no longer grows). shape: linear or sigmoid (steepness: slope of the logistic, 8 is moderate).
# max_pulse_width / max_current: hard limits, never exceeded. max_step: largest change of the
# modulated quantity from one pulse to the next (it must allow the onset, threshold plus a
# little, in one step). deadband: drives at or below it give no pulse.
channels:
  biceps:
    muscle: flexor
    modulation: pulse_width
    shape: sigmoid
    steepness: 6.0
    threshold: 100.0e-6      # s
    saturation: 350.0e-6     # s
    current: 0.030           # A, fixed
    max_pulse_width: 400.0e-6
    max_current: 0.040
    max_step: 200.0e-6       # s per pulse
    deadband: 1.0e-4
  triceps:
    muscle: extensor
    modulation: pulse_width
    shape: linear
    threshold: 120.0e-6
    saturation: 380.0e-6
    current: 0.035
    max_pulse_width: 400.0e-6
    max_current: 0.040
    max_step: 200.0e-6
    deadband: 1.0e-4
