"""The digital twin: synthetic sensors (camera, OCT B-scan) of the simulated robot and tissue."""
