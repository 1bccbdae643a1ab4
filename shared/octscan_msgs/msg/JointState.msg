# Bridge -> backend: measured joint positions x (motor side: backlash and tendon slack are not seen here).

uint8 MOTION_FOLLOWING=0  # tracking the last accepted command
uint8 MOTION_HOLDING=1    # holding position: no command yet, watchdog, or backend lost
uint8 MOTION_STOPPED=2    # E-stop engaged or a fault latched: stopped, commands refused until reset

Envelope header
float64[5] position       # measured x [rad, mm, mm, mm, mm]
float64[5] velocity       # measured joint speed [rad/s, mm/s, mm/s, mm/s, mm/s]
float64[5] target         # the target the low-level control is tracking now
int64 last_command_seq    # header.seq of the last accepted JointCommand (-1 before the first)
uint8 motion              # one of MOTION_*
