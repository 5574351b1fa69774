"""Particle storage, neighbour grid, stepping, Rerun recording and the CLI."""
