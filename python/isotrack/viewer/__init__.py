"""Interactive viewer in the browser: `isotrack view` (server.py), wire format (protocol.py),
static page (static/). Needs starlette and uvicorn, not PyTorch."""

from __future__ import annotations

from .server import create_app, register, serve

__all__ = ["create_app", "register", "serve"]
