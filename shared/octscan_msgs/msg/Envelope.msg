# First field (named header) of every octscan message: protocol version, sequence number, time.
# A receiver rejects a message whose protocol_version differs from its own (and counts it).

uint16 PROTOCOL_VERSION=1

uint16 protocol_version  # major version of the protocol: 1 for shared/PROTOCOL.md
uint16 protocol_minor    # additions a receiver of the same major version may ignore
uint64 seq               # per key expression: 0 for the first message, then +1 each message
int64 stamp_ns           # sender's clock [ns]: capture time for sensor data; simulated time in lock-step mode
