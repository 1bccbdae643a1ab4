# Backend -> digital twin in lock-step mode (a query): advance simulated time.

Envelope header
int64 advance_ns          # > 0; the twin runs its joint loop, camera and OCT over this much simulated time
int64 after_command_seq   # start once the JointCommand with this header.seq has arrived, accepted or not (-1: do not wait)
