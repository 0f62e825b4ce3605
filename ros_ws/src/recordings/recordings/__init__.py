"""Teleoperation recordings: reading MCAP files, labelling their frames, making data sets."""
