# What a stimulator (fes_stimulation, or the device bridge fes_device) does with the programs and
# commands it receives: one report per event, naming the program by its id. A monitor (the
# ~/execute action) ends its goal when stimulation stops.

uint8 ARMED = 0          # event: the arm step was taken; programs are stimulated from now on
uint8 DISARMED = 1       # event: disarmed; programs are refused, every channel ramps to zero
uint8 STARTED = 2        # event: the program's first pulse was sent
uint8 ENDED = 3          # event: its last pulse was sent; the final posture holds (until told otherwise)
uint8 STOPPED = 4        # event: a ramp to zero began (stop, watchdog, late, superseded; why in message)
uint8 REFUSED = 5        # event: a program (or a command, for the bridge) was refused (why in message)
uint8 OFF = 6            # event: every channel at zero: the explicit zero command was sent
uint8 DEVICE = 7         # event (bridge): the device link changed (connected, lost, error)

uint8 IDLE = 0           # state: no pulses
uint8 RUNNING = 1        # state: following a program
uint8 HOLDING = 2        # state: holding the final posture's pulses
uint8 RAMPING_DOWN = 3   # state: ramping every channel to zero

std_msgs/Header header   # stamp: when the event happened (node clock)
uint8 event              # one of the event constants above
string program_id        # the program concerned (32 hex digits; empty if none)
uint8 state              # the stimulator state after the event, one of the state constants
bool armed               # whether stimulation is armed
string message           # what happened, in a sentence (why)
