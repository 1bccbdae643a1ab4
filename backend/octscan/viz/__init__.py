"""The 3D view of the scan (viser): reads the latest state, never blocks the loop."""
