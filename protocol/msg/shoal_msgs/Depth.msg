# Pressure sensor sample and the depth derived from it.
shoal_msgs/MsgHeader header
# Absolute pressure (Pa).
float64 pressure_pa
# Depth below the surface, positive down (m), computed by the sensor.
float64 depth_m
# One-sigma noise of depth_m (m).
float64 depth_sigma_m
