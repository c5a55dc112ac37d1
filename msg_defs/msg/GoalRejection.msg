# Why an ExecuteMovement goal was rejected (the action protocol only says "not accepted").
builtin_interfaces/Time stamp   # when it was rejected (node clock)
uint8[16] goal_id               # the goal's UUID, as the client sent it
string reason                   # the reason, in a sentence
