"""Simulated bilateral teleoperation: scripted master, PD slave in the plant, labels (paper §4.1)."""
