"""Tests of the offline commands, ``halfstep simulate`` and ``halfstep check``."""
