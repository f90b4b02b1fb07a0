geometry_msgs/Pose pose
# Row-major 6x6 covariance of (x, y, z, rotation about X, rotation about Y, rotation about Z).
float64[36] covariance
