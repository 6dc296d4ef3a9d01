"""The task description, below everything that produces or uses paths: the peg-in-hole rig
(its file format and validation) and the kinematic insertion/collision check of a path."""
