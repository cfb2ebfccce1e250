"""Experiment grids: the paper's runs as specs, their cost and the process-pool runner."""
