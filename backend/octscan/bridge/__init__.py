"""Zenoh transport and the robot-bridge client library (shared/PROTOCOL.md)."""
