"""The MuJoCo backend of the simulated slave: the plate built from the rig, the peg, the servo."""
