# One stimulation pulse per channel of a multi-channel stimulator (FES), sent at the
# stimulation frequency while a program runs. A value of 0 means no pulse on that channel.
# SI units: pulse widths in s, currents in A, frequency in Hz.

std_msgs/Header header     # stamp: the pulse instant, program start + k / frequency (node clock)
string[] channels          # channel names, as in the calibration (e.g. "biceps", "triceps")
string[] muscles           # the muscle each channel drives: "flexor" or "extensor"
float64[] pulse_width      # pulse width per channel [s]
float64[] current          # pulse amplitude per channel [A]
float64[] drive            # the muscle drive u_i [-] the pulse realises through the recruitment curve
float64 frequency          # pulse rate [Hz]
uint8 state                # one of the constants below
string message             # why, when ramping down (stop, stale program, watchdog, refusal)
string program_id          # the program the pulse belongs to (empty: none)

uint8 RUNNING = 0          # following a program
uint8 HOLDING = 1          # the program ended: holding its last pulse for hold_after_end
uint8 RAMPING_DOWN = 2     # ramping every channel to zero
uint8 OFF = 3              # every channel at zero at once: the explicit zero of a shutdown
