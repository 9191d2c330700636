"""Nodes that exist only for the simulator: the simulated vehicle and the demo recorder."""
