"""The web panel and the line protocol over WebSocket (docs/web.md).

The only package that imports aiohttp. ``WebServer`` serves the panel's
static files (shipped in ``static/``, no network needed) and ``/ws``: one
command per message, one reply per message in order, plus a status stream.
"""

from halfstep.web.app import WebServer, make_app

__all__ = ["WebServer", "make_app"]
