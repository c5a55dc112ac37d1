# What the plant executes: sent when a program starts, ends or is refused, and when a
# streamed command source takes over. SI units.

uint8 HOLDING = 0        # holding a posture (beta = last beta, N = c_rest)
uint8 WAITING = 1        # a program is loaded; its t = 0 lies ahead
uint8 EXECUTING = 2      # executing a program
uint8 STREAMING = 3      # following streamed descending commands

std_msgs/Header header                  # stamp: the plant clock (joint_states time) of this report
uint8 mode                              # one of the constants above
builtin_interfaces/Time program_stamp   # header.stamp of the program concerned (zero: none, or "on arrival")
builtin_interfaces/Time start_stamp     # joint_states time of that program's t = 0
float64 start_time                      # simulated time [s] of that program's t = 0
float64 end_time                        # simulated time [s] of its last sample
uint32 programs_executed                # programs accepted since start
uint32 programs_refused                 # programs refused since start
string message                          # what happened, in a sentence (the reason of a refusal)
