# Doppler velocity log: velocity over ground in the body frame.
shoal_msgs/MsgHeader header
# (u, v, w) in m/s; meaningful only when bottom_lock is true.
geometry_msgs/Vector3 velocity_body_mps
# False when the DVL has lost bottom lock (velocity then carries no information).
bool bottom_lock
# One-sigma noise (m/s), the same for each of the three axes, as the instrument reports it;
# must be > 0 for the filter to use the measurement.
float64 velocity_sigma_mps
