# What the plant does with the programs it receives: one report per event, naming the program
# by its id, and when a streamed command source takes over. SI units.

uint8 HOLDING = 0        # holding a posture (beta = last beta, N = c_rest)
uint8 WAITING = 1        # a program is loaded; its t = 0 lies ahead
uint8 EXECUTING = 2      # executing a program
uint8 STREAMING = 3      # following streamed descending commands (or stimulated muscles)

uint8 ACCEPTED = 0       # event: the program was accepted (its t = 0 may lie ahead)
uint8 STARTED = 1        # event: its t = 0 was executed
uint8 ENDED = 2          # event: its last sample was executed; the final posture holds
uint8 REFUSED = 3        # event: it was refused (the reason in message); the command in force holds
uint8 STOPPED = 4        # event: it was superseded before its end (a program spliced in, a stream)
uint8 MODE = 5           # event: the mode changed for another reason (a stream took over, a watchdog)
uint8 NOT_EXECUTED = 6   # event: this plant does not execute programs (its muscles are stimulated)

std_msgs/Header header                  # stamp: the plant clock (joint_states time) of this report
uint8 event                             # one of the event constants above
string program_id                       # the program the event concerns (empty: none)
uint8 mode                              # the mode after the event, one of the mode constants
builtin_interfaces/Time program_stamp   # header.stamp of that program
builtin_interfaces/Time start_stamp     # joint_states time of that program's t = 0
float64 start_time                      # simulated time [s] of that program's t = 0
float64 end_time                        # simulated time [s] of its last sample
uint32 programs_executed                # programs accepted since start
uint32 programs_refused                 # programs refused since start
string message                          # what happened, in a sentence (the reason of a refusal)
