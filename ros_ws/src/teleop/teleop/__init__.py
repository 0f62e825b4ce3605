"""Teleoperation: an operator's tool twist and gripper command drive the arm through IK."""
