"""The octscan service: FastAPI app, control loop, streams, recording and reports."""
