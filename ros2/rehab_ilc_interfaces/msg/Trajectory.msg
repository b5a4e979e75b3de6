# The trajectory a station sends for one cycle (proto/README.md, "Trajectory"): one value
# per sample, sample 0 first, every `ts` seconds.

# Station id (as configured, e.g. station-1).
string station
# 1-based number of the cycle this trajectory is for.
uint64 cycle
# Sample time [s].
float64 ts
# Plate tilt per sample [deg].
float64[] alpha
# Plate position per sample [m].
float64[] y
# true: do not move; alpha and y then hold the safe hold pose.
bool halt
# true: a new patient's calibration cycle (ask the patient for a light, steady push).
bool calibration
