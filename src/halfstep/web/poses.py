"""``/poses``: the panel's named poses over HTTP (docs/web.md, "Poses").

- ``GET /poses``: ``{"file": path, "poses": [{"name": .., "counters": [6]}, ..]}``;
- ``PUT /poses/NAME`` with ``{"counters": [6 integers]}``: save (or replace) it;
- ``DELETE /poses/NAME``: remove it (404 if there is none);
- ``GET /poses/NAME/move?from=c0,..,c5&speed=together|full``: ``{"command": ..}``,
  the set that goes there from those counters (``null`` when already there).
  The panel sends that command itself, over its WebSocket, like any other.

Errors are ``{"error": message}`` with status 400 (bad input), 404 (no such
pose), 403 (a page of another origin) or 500 (the file cannot be used). The
file is read and written in a worker thread, never on the event loop. Changes
are refused to pages the WebSocket would refuse (``hosts.origin_refusal``).
"""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

from aiohttp import web

from halfstep.poses import PoseError, PoseFile, check_counters, check_name, move_to
from halfstep.protocol.arm import ArmSpec
from halfstep.web.hosts import Access, Refusals, local_address, origin_refusal

log = logging.getLogger(__name__)

# A pose is six integers: anything longer is no pose.
_MAX_BODY = 4096


class PoseRoutes:
    def __init__(
        self, poses: PoseFile, arm: ArmSpec, access: Access, refusals: Refusals | None = None
    ) -> None:
        self._poses = poses
        self._arm = arm
        self._access = access
        self._refusals = refusals or Refusals(log)
        self._lock = asyncio.Lock()  # one read-modify-write of the file at a time

    def add_to(self, app: web.Application) -> None:
        app.router.add_get("/poses", self.list)
        app.router.add_put("/poses/{name}", self.save)
        app.router.add_delete("/poses/{name}", self.delete)
        app.router.add_get("/poses/{name}/move", self.move)

    async def list(self, request: web.Request) -> web.Response:
        try:
            poses = await asyncio.to_thread(self._poses.load)
        except PoseError as error:
            return _error(500, str(error))
        return web.json_response(
            {
                "file": str(self._poses.path),
                "poses": [{"name": n, "counters": list(c)} for n, c in sorted(poses.items())],
            }
        )

    async def save(self, request: web.Request) -> web.Response:
        refused = self._refusal(request)
        if refused is not None:
            return refused
        name = request.match_info["name"]
        if request.content_length is not None and request.content_length > _MAX_BODY:
            return _error(400, "a pose is six counters: the body is too long")
        try:
            check_name(name)
            body: Any = json.loads(await request.text())
            counters = check_counters(body.get("counters") if isinstance(body, dict) else None)
        except (ValueError, PoseError) as error:
            return _error(400, str(error))
        except LookupError:  # a charset Python does not know
            return _error(400, f"the body's charset {request.charset!r} is unknown")
        async with self._lock:
            try:
                await asyncio.to_thread(self._poses.save, name, counters)
            except PoseError as error:
                return _error(500, str(error))
        log.info("pose %s saved: %s", name, counters)
        return web.json_response({"name": name, "counters": list(counters)})

    async def delete(self, request: web.Request) -> web.Response:
        refused = self._refusal(request)
        if refused is not None:
            return refused
        name = request.match_info["name"]
        async with self._lock:
            try:
                check_name(name)
                found = await asyncio.to_thread(self._poses.delete, name)
            except PoseError as error:
                return _error(400, str(error))
        if not found:
            return _error(404, f"no pose {name!r}")
        log.info("pose %s deleted", name)
        return web.json_response({"name": name, "deleted": True})

    async def move(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        speed = request.query.get("speed", "together")
        if speed not in ("together", "full"):
            return _error(400, f"speed is together or full, got {speed!r}")
        try:
            current = check_counters([int(c) for c in request.query.get("from", "").split(",")])
            check_name(name)
            poses = await asyncio.to_thread(self._poses.load)
        except ValueError:
            return _error(400, "from= must be the six counters, like 0,0,0,0,0,0")
        except PoseError as error:
            return _error(400, str(error))
        target = poses.get(name)
        if target is None:
            return _error(404, f"no pose {name!r}")
        command = move_to(current, target, self._arm, together=speed == "together")
        return web.json_response({"name": name, "command": command})

    def _refusal(self, request: web.Request) -> web.Response | None:
        why = origin_refusal(request.headers.get("Origin"), local_address(request), self._access)
        if why is None:
            return None
        self._refusals.refused(request, "pose change refused: %s", why)
        return _error(403, f"forbidden: {why}")


def _error(status: int, message: str) -> web.Response:
    return web.json_response({"error": message}, status=status)
