"""The kinematic simulation of Section V: true robot, planar tissue, contact model, scan runner."""
