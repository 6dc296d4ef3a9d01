"""Shared teleoperation: authority merge, agents, clock estimation."""
