# Digital twin -> backend: the reply to a SimStepRequest, sent after everything the step
# produced has been published; a client waits until it has received these sequence numbers.

Envelope header
bool ok
string error              # why the step was refused ("" when ok)
int64 sim_time_ns         # simulated time after the step
uint64 joint_state_seq    # header.seq of the last JointState published
uint64 frame_seq          # of the last EndoscopeFrame (0 with frames_published 0)
uint64 bscan_seq          # of the last BScan
uint64 truth_seq          # of the last GroundTruth
uint32 frames_published   # during this step
uint32 bscans_published
