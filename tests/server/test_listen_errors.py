"""``halfstep serve`` says why it cannot listen: a host that does not resolve."""

from __future__ import annotations

import subprocess
import sys

from .conftest import TIMEOUT_S


def test_a_host_that_does_not_resolve_says_why_with_status_2() -> None:
    # getaddrinfo's errors carry negative error numbers (EAI_*): os.strerror
    # of one is "unknown error -2", which said nothing of the name.
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "halfstep",
            "serve",
            "--host",
            "no-such-host.invalid",
            "--insecure",
            "--port",
            "0",
            "--no-http",
        ],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S * 2,
        check=False,
    )
    assert result.returncode == 2, result.stderr
    assert "halfstep: cannot listen on no-such-host.invalid:0: " in result.stderr
    assert "unknown error" not in result.stderr
    assert "Traceback" not in result.stderr
