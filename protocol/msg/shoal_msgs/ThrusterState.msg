# Thruster state as the vehicle reports it.
shoal_msgs/MsgHeader header
# Rotor command per thruster, in the units of the thruster model's input (thrust = gain * x * |x|).
float64[] rotor_command
# Thrust per thruster (N) when the vehicle measures it; empty otherwise, else same length as rotor_command.
float64[] thrust_n
