"""Experiments of the thesis run in simulation over many seeds, and their reports."""
