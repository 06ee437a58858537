"""Motion as descriptions, never as per-step loops (docs/architecture.md).

A ``Run`` is every half-step one motor makes for one instruction: the k-th
step (k = 1 .. count) is due at ``first_ns + (k - 1) * interval_ns``. A run of
10**9 steps costs what a run of 10 does.
"""

from __future__ import annotations

from dataclasses import dataclass

from halfstep.protocol.model import Motor


@dataclass(frozen=True, slots=True)
class Run:
    """The half-steps of one motor for one instruction.

    ``direction`` is +1 (R: the counter goes up) or -1 (L). ``count`` is
    ``None`` for a run with no end of its own (unit U). ``run_id`` numbers the
    runs an engine has made, so a driver can tell a shortened run from a new
    one.
    """

    run_id: int
    motor: Motor
    direction: int
    first_ns: int
    interval_ns: int
    count: int | None

    @property
    def start_ns(self) -> int:
        """When the instruction started: one interval before the first step."""
        return self.first_ns - self.interval_ns

    def steps_until(self, t_ns: int) -> int:
        """How many of this run's steps are due at or before ``t_ns``."""
        if t_ns < self.first_ns:
            return 0
        due = (t_ns - self.first_ns) // self.interval_ns + 1
        return due if self.count is None or due < self.count else self.count

    def step_ns(self, k: int) -> int:
        """When step ``k`` (1-based) is due."""
        return self.first_ns + (k - 1) * self.interval_ns

    @property
    def last_ns(self) -> int | None:
        """When the last step is due, or ``None`` if the run has no end."""
        if self.count is None:
            return None
        return self.step_ns(self.count)

    def truncated(self, t_ns: int) -> Run:
        """This run cut at ``t_ns``: the steps due at or before it, none after."""
        count = self.steps_until(t_ns)
        return Run(self.run_id, self.motor, self.direction, self.first_ns, self.interval_ns, count)
