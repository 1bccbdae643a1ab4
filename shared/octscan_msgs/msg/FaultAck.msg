# Operator, through the backend -> bridge (protocol minor 1): acknowledge latched faults.
# A latched fault (STATE_FAULT, e.g. command_timeout) refuses every command until acknowledged;
# after the acknowledgement nothing moves until a new command arrives.

Envelope header
string code               # the latched fault to clear; "" clears every latched fault
string operator           # who acknowledged, for the bridge's log
