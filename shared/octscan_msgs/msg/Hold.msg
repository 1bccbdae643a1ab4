# Backend -> bridge (protocol minor 1): stop following on purpose, e.g. because a scan ended.
# The bridge holds at its measured position and raises no fault; neither its command watchdog nor
# its command-loss latch runs until the next accepted JointCommand.

Envelope header
string reason             # for people, e.g. "scan 20261214-101500-ab12cd done"
