"""Offline tools of the recordings package: scoring the automatic labeller on a data set."""
