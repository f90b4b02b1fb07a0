# One filter's state estimate for one vehicle.
shoal_msgs/MsgHeader header
# Process model of the filter that produced it: kinematic, dynamic, neural, ...
string model
# Standard odometry: header.frame_id "ned", pose of the body origin in NED, twist in the body
# frame (child_frame_id "<vehicle>/base_link"). Roll is estimated by kinematic-ins only;
# pitch is the trim-pitch state of kinematic, dynamic* and neural and the attitude pitch
# of kinematic-ins; both are zero for a filter without the state.
# Covariance rows and columns for states the filter does not estimate are zero, except the
# diagonal, which is -1 for such states.
nav_msgs/Odometry odometry
# Estimated water current over ground (north, east) in m/s, when the filter estimates it.
bool has_current
float64 current_north_mps
float64 current_east_mps
