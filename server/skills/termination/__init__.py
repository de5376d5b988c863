"""Termination handlers: when a skill is over, and why."""
