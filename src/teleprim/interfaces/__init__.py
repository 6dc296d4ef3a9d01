"""Live interfaces: where a person (the browser console) or a robot (ROS 2) takes part.

Everything here runs the same control law as the simulations (``sharing``), paced to the
wall clock, with the refusals a server that moves a robot needs.
"""
