# Bridge -> backend, at 10 Hz and at once when state, backend_alive or active_faults change.

uint8 STATE_OK=0          # following commands
uint8 STATE_HOLDING=1     # holding position: no command yet, watchdog, or backend lost
uint8 STATE_ESTOP=2       # E-stop engaged
uint8 STATE_FAULT=3       # a latched fault (command_timeout, a drive error): refuses commands until a FaultAck

Envelope header
string bridge_name
string time_mode          # "realtime" or "lockstep"
uint8 state               # one of STATE_*
bool backend_alive        # the bridge sees the backend's liveliness and heartbeat
int64 sim_time_ns         # elapsed on the bridge's monotonic clock since it started (simulated in lock-step)
uint64 commands_accepted
uint64 rejected_malformed # undecodable payload, wrong length, wrong message type
uint64 rejected_version   # protocol_version (or key version) not this bridge's
uint64 rejected_nonfinite # NaN or infinity in a command
uint64 rejected_estop     # commands while the E-stop is engaged or a fault is latched
uint64 rejected_stale     # seq not increasing, or stamp older than the last accepted one
uint64 clamped_to_limits  # commands whose target was clamped to the joint limits
uint64 watchdog_trips     # times the command watchdog put the robot on hold
float64 joint_loop_hz     # measured rates over the last second
float64 camera_hz
float64 oct_hz
string[] active_faults
