"""``python -m bench.realtime``: every real-time benchmark, beside the baseline."""

from bench.realtime import main

main()
