# Standard ROS 2 header: time stamp and coordinate frame.
builtin_interfaces/Time stamp
string frame_id
