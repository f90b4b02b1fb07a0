# The path a vehicle's guidance follows, for cross-track error and plots.
shoal_msgs/MsgHeader header
# Course name: be1, be2, be3, random, or a waypoint file's name.
string course
# Polyline vertices: north, east, down (m). Equal lengths. Empty for courses without a path (random).
float64[] north_m
float64[] east_m
float64[] down_m
