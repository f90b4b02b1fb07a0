# Counters of one estimator instance, cumulative since it started.
# header.stamp: the estimator's wall clock at publication (the log time in a replay).
shoal_msgs/MsgHeader header
string instance
uint32 vehicles
uint64 received
uint64 decoded
# Rejected by reason (see docs/protocol.md, "Decoding errors").
uint64 rejected_key
uint64 rejected_truncated
uint64 rejected_encapsulation
uint64 rejected_oversize
uint64 rejected_non_finite
uint64 rejected_invalid
# Dropped because a worker queue was full (overflow policy) or the message was too late.
uint64 dropped_overflow
uint64 dropped_late
uint32 queue_depth
# Telemetry refused before the filters (stamp zero or too far from the vehicle's clock;
# duplicated header), and vehicle clock resets adopted.
uint64 rejected_stamp
uint64 dropped_duplicate
uint64 clock_resets
# Messages of new vehicles dropped because max_vehicles were held.
uint64 dropped_refused
# Log records lost to write errors (disk full, I/O errors) since the start.
uint64 log_errors
