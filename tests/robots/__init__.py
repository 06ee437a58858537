"""Tests of the robot drivers: one contract suite every driver passes."""
