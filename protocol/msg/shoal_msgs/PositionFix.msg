# Absolute position fix in the local NED frame of the fleet.
shoal_msgs/MsgHeader header
uint8 SOURCE_ACOUSTIC=0
uint8 SOURCE_GPS=1
# One of the SOURCE_* constants. Acoustic (USBL-like) fixes arrive late: stamp is the time of the fix.
uint8 source
# North, east, down of the vehicle (m).
geometry_msgs/Point position_ned_m
# Row-major 3x3 covariance of position_ned_m (m^2).
float64[9] covariance_ned_m2
