"""The real-time shell around the engine: the step clock (docs/server.md, "Timing").

``StepDispatcher`` hands each step of the engine's runs to the robot, given
the time; ``StepProcess`` runs it against the OS clock in a process of its
own, ``StepThread`` in a thread of the server's.
"""

from halfstep.realtime.dispatcher import StepDispatcher
from halfstep.realtime.process import RobotSpec, StepProcess
from halfstep.realtime.thread import StepThread, TimingMode

__all__ = ["RobotSpec", "StepDispatcher", "StepProcess", "StepThread", "TimingMode"]
