# A station's status (proto/README.md, "Status"), published on every change on
# /<namespace>/<station>/status with durability transient_local and depth 1: a late
# subscriber gets the last status at once.

# Station id (as configured, e.g. station-1).
string station
# Pseudonym of the patient in session; empty while idle (never a name).
string patient
# The cycle the station expects next.
uint64 cycle
# Learning law (e.g. aoilc).
string law
# Learning state (proto/README.md: learning, converged, halted, ...).
string state
# Whether the robot the station serves is present.
bool robot_online
# The robot the station serves (its id); empty while none has announced itself.
string robot
# The alarm signal to give (low, medium, high); empty when there is none.
string alarm_signal
# Codes of the alarms shown, highest priority first (proto/README.md, "Alarms").
string[] alarms
# Cycles of the session the patient broke off.
uint64 aborted_cycles
# Whether the pending cycle is a calibration cycle.
bool calibrating
# Why the station holds its robot though nobody halted it: rest, complete, or empty.
string hold
# When the rest ends [Unix s]; 0 unless hold is rest.
float64 rest_until
# The whole status as JSON (proto/schemas/status.schema.json).
string json
