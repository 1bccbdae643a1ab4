# Bridge -> backend: an event worth an operator's attention (raised or cleared).

uint8 SEVERITY_INFO=0
uint8 SEVERITY_WARNING=1
uint8 SEVERITY_ERROR=2

Envelope header
string code               # stable identifier, e.g. "watchdog_hold", "estop", "command_rejected"
uint8 severity            # one of SEVERITY_*
bool active               # true when raised; false when cleared, or for an event (command_rejected)
string message            # one line for a person
