"""Trajectory generators: where the arm should be at each tick."""
