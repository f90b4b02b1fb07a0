# One measurement update of one filter: the innovation, its covariance and the gate verdict.
# header.stamp is the measurement's stamp (not the time the update ran); header.seq counts
# the filter's Innovation messages.
shoal_msgs/MsgHeader header
# Process model of the filter (the <model> of the key): kinematic, dynamic, neural, ...
string model
uint8 KIND_DVL=0
uint8 KIND_YAW_RATE=1
uint8 KIND_HEADING=2
uint8 KIND_DEPTH=3
uint8 KIND_POSITION=4
# One of the KIND_* constants: which measurement model was applied.
uint8 kind
# Innovation y = z - h(x) in the measurement's units: DVL (u, v, w) m/s; yaw rate rad/s;
# heading rad (wrapped to (-pi, pi]); depth m; position fix (north, east[, down]) m.
# 1 to 3 elements.
float64[] innovation
# Innovation covariance S = H P H' + R, row-major, len(innovation)^2 elements, same units squared.
float64[] innovation_covariance
# Normalised innovation squared y' S^-1 y: the statistic the chi-square gate tests.
float64 nis
# True when the gate rejected the measurement (the state was not updated).
bool gated
