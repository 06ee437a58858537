"""``python -m halfstep``: the same as the ``halfstep`` command."""

from halfstep.cli.main import main

raise SystemExit(main())
