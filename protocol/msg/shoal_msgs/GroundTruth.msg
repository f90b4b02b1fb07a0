# True state from a simulator (never from a real vehicle).
shoal_msgs/MsgHeader header
# Position of the body origin, NED (m).
geometry_msgs/Point position_ned_m
# Rotation taking body vectors into NED.
geometry_msgs/Quaternion ned_from_body
# (u, v, w) over ground, body frame (m/s).
geometry_msgs/Vector3 velocity_body_mps
# (p, q, r), body frame (rad/s).
geometry_msgs/Vector3 angular_rate_body_radps
# Water current over ground, NED (m/s).
geometry_msgs/Vector3 current_ned_mps
