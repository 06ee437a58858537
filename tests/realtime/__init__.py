"""Tests of the step clock: the dispatcher in virtual time, the thread in real time."""
