"""Runs of a protocol from a config: offline, in real time, and re-simulated from a log."""
