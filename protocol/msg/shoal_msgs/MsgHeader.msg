# Carried first by every Shoal message.
# stamp: measurement time on the sensor's clock (simulated or real), not arrival time.
builtin_interfaces/Time stamp
# Per-publisher sequence number from 0, +1 per message on one key (wrapping at 2^32); gaps
# show loss, decreases show reordering.
uint32 seq
