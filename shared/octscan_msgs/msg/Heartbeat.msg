# Both ways, at a fixed rate (50 Hz by default): "I am here and running".
# A receiver declares the sender lost when no heartbeat came for 100 ms (five periods).

Envelope header
string sender             # "backend" or "bridge"
float64 period_s          # the sender's heartbeat period
