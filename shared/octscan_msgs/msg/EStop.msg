# Anyone -> bridge: engage (stop now, refuse motion) or reset the emergency stop.

Envelope header
bool engage               # true: stop and latch; false: reset (motion is accepted again)
string reason
