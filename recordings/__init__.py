"""MCAP recording, reading, Rerun export and replay of bench runs."""
