"""The real-time shell around the engine: the step clock (docs/server.md, "Timing").

``StepDispatcher`` hands each step of the engine's runs to the robot, given
the time; ``StepThread`` runs it against the OS clock in a thread of its own.
"""

from halfstep.realtime.dispatcher import StepDispatcher
from halfstep.realtime.thread import StepThread, TimingMode

__all__ = ["StepDispatcher", "StepThread", "TimingMode"]
