# Why an ExecuteMovement goal was rejected (the action protocol itself only says "not accepted").
# Published on ~/execute/rejected by the action server; the goal's fields are echoed.
builtin_interfaces/Time stamp   # when it was rejected (node clock)
float64 pf                      # the goal's fields, as received
float64 p_h
float64 duration
bool replan
float64 tolerance
string reason                   # the reason, in a sentence
