# Hydrodynamic coefficients identified online for one vehicle.
shoal_msgs/MsgHeader header
uint8 STATUS_IDENTIFIED=0
uint8 STATUS_NOT_EXCITED=1
uint8 STATUS_CONSTRAINED=2
# Coefficient names, e.g. "X_u", "X_uu", "X_udot" (see docs/identification.md). All arrays have equal length.
string[] names
# Values in SI units (N s/m, N s^2/m^2, kg, ...).
float64[] values
# One-sigma standard deviations, same units.
float64[] std_devs
# One STATUS_* per coefficient.
uint8[] status
# Rows fitted at this refit (the held-out rows not counted).
uint32 window_rows
# True when this set was handed over to the dynamic model.
bool adopted
