"""Tests of the real-time shell: the whole path in virtual time, the step clock
in an event loop, and the step process for real (loose bounds only)."""
