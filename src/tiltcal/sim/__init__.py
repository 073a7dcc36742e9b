"""Simulation: synthetic captures, rendered images and the paper's experiments."""
