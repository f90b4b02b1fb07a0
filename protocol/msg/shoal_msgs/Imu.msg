# Inertial measurement unit sample, body frame (SNAME: x forward, y starboard, z down).
shoal_msgs/MsgHeader header
# Accelerometer: specific force f = a - g (m/s^2). At rest and level it reads (0, 0, -9.81).
geometry_msgs/Vector3 specific_force_body_mps2
# Gyro: angular rate (p, q, r) about body axes (rad/s).
geometry_msgs/Vector3 angular_rate_body_radps
# True when the unit reports an attitude solution in ned_from_body.
bool has_orientation
# Rotation taking body vectors into NED (unit quaternion); (0, 0, 0, 1) when has_orientation is false.
geometry_msgs/Quaternion ned_from_body
