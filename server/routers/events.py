"""``WS /api/events``: the console's state pushed to subscribers, one JSON text per message.

Open with ``?token=…`` (or the Bearer header). The first message is the whole status, so a
client never needs to poll. Every message has a ``type``:

- ``state``: every field of ``GET /api/status``, sent whenever the state, the homing, the
  active run or a fault changes;
- ``progress``: ``run_id``, ``t`` (plan time, s), ``duration_s``, ``progress`` (0…1), twenty a
  second while a run is active;
- ``sample``: ``run_id``, ``t``, ``lengths`` (6), ``gripper`` ([x, y, z] by forward kinematics,
  or null) — each position the worker reads from the indexers;
- ``run``: ``run`` (as ``GET /api/runs/{id}`` without samples) when a run starts, ends, and
  when its tracking errors are ready;
- ``fault``: ``fault`` {reason, unit, message, position_uncertain, run_id, at};
- ``estop``: ``latency_ms`` from the request to K on the line, as the worker measured it;
- ``plan``: ``id``, ``planner`` when a plan is stored; ``stats``: ``link`` (link statistics,
  twice a second); ``error``: ``message`` when the worker refused a command.

A refused handshake is HTTP 401 (a browser sees the socket close before it opens). A client that
falls too far behind is closed with code 1013 and should reconnect.
"""

from __future__ import annotations

import asyncio
import contextlib
import json

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse

from ..auth import websocket_authorized
from ..console import Console

router = APIRouter(tags=["events"])


@router.websocket("/api/events")
async def events(websocket: WebSocket) -> None:
    if not websocket_authorized(websocket):
        # Refused in the handshake: HTTP 401 where the server can send it, else close (403).
        if "websocket.http.response" in websocket.scope.get("extensions", {}):
            await websocket.send_denial_response(
                JSONResponse({"detail": "missing or wrong token"}, status_code=401)
            )
        else:
            await websocket.close(code=1008, reason="missing or wrong token")
        return
    console: Console = websocket.app.state.console
    await websocket.accept()
    sub = console.hub.subscribe()
    reader = asyncio.create_task(_discard_incoming(websocket))
    try:
        await websocket.send_text(json.dumps({"type": "state", **console.status()}))
        while True:
            getter = asyncio.ensure_future(sub.queue.get())
            done, _ = await asyncio.wait({getter, reader}, return_when=asyncio.FIRST_COMPLETED)
            if reader in done:
                getter.cancel()
                return
            text = getter.result()
            if text is None:
                await websocket.close(code=1001, reason="console shutting down")
                return
            if sub.overflowed:
                await websocket.close(code=1013, reason="too slow: reconnect")
                return
            await websocket.send_text(text)
    except (WebSocketDisconnect, RuntimeError):
        return
    finally:
        console.hub.unsubscribe(sub)
        reader.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await reader


async def _discard_incoming(websocket: WebSocket) -> None:
    """Read and drop whatever the client sends, so a disconnect is noticed at once."""
    with contextlib.suppress(WebSocketDisconnect, RuntimeError):
        while True:
            await websocket.receive_text()
