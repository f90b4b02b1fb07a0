# Heading (magnetometer or gyrocompass).
shoal_msgs/MsgHeader header
# Yaw from north, clockwise positive seen from above, in (-pi, pi] (rad).
float64 yaw_rad
# One-sigma noise (rad).
float64 yaw_sigma_rad
