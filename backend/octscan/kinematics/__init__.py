"""Kinematics of Section III: instrument, endoscope camera, pinhole camera, mapping to joints."""
