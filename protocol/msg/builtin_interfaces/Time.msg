# Time since an epoch: seconds plus nanoseconds (0 <= nanosec < 1e9).
int32 sec
uint32 nanosec
