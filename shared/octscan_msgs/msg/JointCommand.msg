# Backend -> bridge: position targets in joint space x (the output of the mapping module, Fig. 3).
# x = [rotation_rad, bending_tendon_mm, insertion_mm, q_c1_mm, q_c2_mm]
# The bridge's low-level position control moves each joint towards its target within its own
# speed limits. A command with a non-finite value is rejected whole and nothing moves.

Envelope header
float64[5] position       # target x [rad, mm, mm, mm, mm]
float64[5] velocity_limit # per-joint speed cap [rad/s, mm/s, mm/s, mm/s, mm/s]; 0 = the bridge's own limit
