"""The panel's counters, arm sketch and "running" follow a ramped motion
(issue 21, item 3): the status message (docs/web.md, section 4) is read from
the session at the instant it is taken, so it shows the ramp's exact
half-steps, in virtual time."""

from __future__ import annotations

from halfstep.config import parse_config
from halfstep.engine.outcomes import Accepted
from halfstep.engine.session import Session
from halfstep.web.status import status_body, take_sample

MS = 1_000_000


def test_the_status_shows_each_instant_of_a_ramp() -> None:
    # decisions.md 8's example: A = 2000, 1 ms a half-step, 2,000 half-steps:
    # full rate after 0.5 s and 250 half-steps, at rest on 2,000 at 2.5 s.
    arm = parse_config({"motor": {"0": {"accel": 2000, "halfsteps_per_degree": 10}}}).arm
    session = Session(arm, 0)
    assert isinstance(session.line("C!W!0,R,H,2000,1", 0), Accepted)
    seen = []
    for t_ms in (0, 100, 250, 500, 1000, 2000, 2500, 2600):
        session.advance(t_ms * MS)
        base = status_body(take_sample(session, t_ms * MS), arm)["motors"][0]
        seen.append((t_ms, base["counter"], base["position"], base["degrees"], base["running"]))
    # Speeding up, the k-th half-step at sqrt(2 k / A): 10 by 0.1 s, 62 by
    # 0.25 s; then 1 ms apart; slowing down the last 250.
    assert seen == [
        (0, 0, 0, 0.0, True),
        (100, 10, 10, 1.0, True),
        (250, 62, 62, 6.2, True),
        (500, 250, 250, 25.0, True),
        (1000, 750, 750, 75.0, True),
        (2000, 1750, 1750, 175.0, True),
        (2500, 2000, 2000, 200.0, False),
        (2600, 2000, 2000, 200.0, False),
    ]
