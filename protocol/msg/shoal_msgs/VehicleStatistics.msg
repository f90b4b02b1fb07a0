# Per-vehicle estimator counters, cumulative since the vehicle's filters were created.
# header.stamp: the estimator's wall clock at publication (the log time in a replay).
shoal_msgs/MsgHeader header
uint64 messages
# Measurements applied, rejected by the Mahalanobis gate, or invalid (bad values).
uint64 accepted
uint64 gated
uint64 invalid
# Measurements older than the filter history (dropped) and late ones applied by re-running.
uint64 late_dropped
uint64 late_applied
# Latency from measurement stamp to estimate publication (ms).
float64 latency_p50_ms
float64 latency_p99_ms
# Telemetry refused before the filters: stamps zero or too far from the vehicle's clock,
# duplicated headers, and clock resets adopted (the filters re-initialised on a new clock).
uint64 rejected_stamp
uint64 duplicates
uint64 clock_resets
