"""Replay of flights in rerun: blueprint and per-signal logging."""
