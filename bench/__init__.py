"""Rig composition, clock, engagement sequencer, safety and the command line."""
