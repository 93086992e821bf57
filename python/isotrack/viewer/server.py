"""The interactive viewer's server: a Starlette app serving the static page and a WebSocket.

Each WebSocket connection gets a :class:`Session`: its own simulation, stepped in a worker
thread (the Rust core releases the GIL), which computes per frame the ground-truth level set
(Zhu–Bridson φ_i, its grid and isoline) and, with a model, φ̂, the learned reconstruction and
its isoline, and streams the result as binary frames (:mod:`isotrack.viewer.protocol`). The
client sends small JSON commands; each is validated and a bad one is answered with an error
message while the stream goes on.

Security: the server binds to 127.0.0.1 by default; the Host header must name an allowed
host (DNS-rebinding guard); a WebSocket whose Origin is neither the page's own host:port nor
a configured origin is refused (close code 1008); only files of the static directory are
served; scene and model names are looked up in the server's own lists, never used as paths.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections import deque
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from . import protocol
from .protocol import CommandError, Frame

STATIC_DIR = Path(__file__).parent / "static"
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
MAX_SESSIONS = 8
MAX_PENDING_COMMANDS = 64
MAX_PENDING_TEXT = 64
DEFAULT_SPEED = 1.0
#: The solver `isotrack view` runs unless told otherwise: the fastest that keeps the physics
#: sound (measured with `isotrack view-measure` on a 2-core machine, session 24: the dam break
#: at 1 440 particles FLIP 60.4–61.2 and PBF 61.1 frames/s, the page's pacing cap; at 10 240
#: FLIP 20.8–20.9, PBF 5.8–9.2; the mouse pool at 9 842 FLIP 38.6). "scene" on the command
#: line runs each scene's own `[physics] solver` instead.
VIEWER_SOLVER = "flip"
SOLVER_CHOICES = ("flip", "pbf", "wcsph", "scene")
log = logging.getLogger("isotrack.viewer")


# --- configuration shared by all sessions ------------------------------------------------


class Catalog:
    """Scenes and models the server offers, by name (names only ever index these dicts)."""

    def __init__(self, scene: str | Path, model, models_dir, spacing: float | None,
                 solver: str | None = None):
        from isotrack import Model, builtin_names
        from isotrack.scenes import scene_text

        self.spacing = spacing
        self.solver = solver
        self.scenes: dict[str, str] = {n: n for n in builtin_names()}
        s = str(scene)
        if s in self.scenes:
            self.start_scene = s
        else:  # a TOML path given on the server's command line
            scene_text(s)  # raises for an unknown name or a missing file
            p = Path(s)
            name = p.stem
            while name in self.scenes:
                name += "_file"
            self.scenes[name] = str(p)
            self.start_scene = name
        self.models: dict[str, Model] = {}
        start_model = None
        if models_dir is not None:
            d = Path(models_dir)
            if not d.is_dir():
                raise NotADirectoryError(f"models directory not found: {d}")
            # The study's fitted baselines (models/baselines/) are offered beside the models.
            for f in sorted(d.glob("*.safetensors")) + sorted(d.glob("baselines/*.safetensors")):
                try:
                    self._add_model(f)
                except (ValueError, RuntimeError, OSError) as e:
                    log.warning("skipping model %s: %s", f, str(e).splitlines()[0])
        if model is not None:
            if isinstance(model, Model):
                # A model built in memory (e.g. `isotrack.constant_model`) goes by its name.
                name = getattr(model, "name", None) or "model"
                start_model = self._add_loaded(model, Path(model.path or name))
            else:
                start_model = self._add_model(Path(model))
        elif self.models:
            start_model = next(iter(self.models))
        self.start_model = start_model or protocol.NO_MODEL

    def _add_model(self, path: Path) -> str:
        from isotrack import load_model

        for name, m in self.models.items():
            if m.path is not None and Path(m.path).resolve() == path.resolve():
                return name
        return self._add_loaded(load_model(path), path)

    def _add_loaded(self, model, path: Path) -> str:
        name = path.stem or "model"
        base, k = name, 2
        while name in self.models or name == protocol.NO_MODEL:
            name = f"{base}-{k}"
            k += 1
        self.models[name] = model
        return name

    def model_names(self) -> list[str]:
        return [protocol.NO_MODEL, *self.models]


# --- one connection ----------------------------------------------------------------------


class Session:
    """One client's simulation, its worker thread and its outgoing message queue."""

    _ids = 0

    def __init__(self, catalog: Catalog, loop: asyncio.AbstractEventLoop):
        Session._ids += 1
        self.id = Session._ids
        self.catalog = catalog
        self.loop = loop
        self.out: asyncio.Queue = asyncio.Queue()
        self.scene = catalog.start_scene
        self.model_name = catalog.start_model
        self.color = "phi_hat"
        # The page's ground-truth checkbox: hidden, its level set and isoline are not computed.
        self.show_truth = True
        self.speed = DEFAULT_SPEED
        self.paused = False
        self.sim = None
        self.epoch = 0
        self.seq = 0
        self.frames_sent = 0
        self.max_active = 0
        self._lock = threading.Lock()
        self._commands: deque = deque()
        self._release_drag = False  # drag_end seen: clear the drag after the next step
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._sent = threading.Event()
        self._sent.set()
        self._snapshot: dict | None = None
        self._encode_ms = 0.0
        self._step_once = False
        self.done: asyncio.Future = loop.create_future()
        self.thread = threading.Thread(
            target=self._run, name=f"isotrack-viewer-{self.id}", daemon=True
        )

    # -- called from the event loop --
    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._sent.set()

    def command(self, cmd: dict) -> None:
        """Queue a validated command for the worker (consecutive drags coalesce)."""
        with self._lock:
            if cmd["type"] == "drag" and self._commands and self._commands[-1]["type"] == "drag":
                self._commands[-1] = cmd
            elif len(self._commands) >= MAX_PENDING_COMMANDS:
                raise CommandError("too many pending commands")
            else:
                self._commands.append(cmd)
        self._wake.set()

    def post_text_now(self, obj: dict) -> None:
        """Queue a JSON text message (from the loop thread); dropped when the queue is full."""
        if self.out.qsize() < MAX_PENDING_TEXT:
            self.out.put_nowait(obj)

    def frame_sent(self) -> None:
        self.frames_sent += 1
        self._sent.set()

    def snapshot(self) -> dict | None:
        """Copies of the last published frame's state (for tests and the debug endpoint)."""
        with self._lock:
            return None if self._snapshot is None else dict(self._snapshot)

    # -- worker thread --
    def _post(self, item) -> None:
        try:
            self.loop.call_soon_threadsafe(self.out.put_nowait, item)
        except RuntimeError:  # the loop is closed: nobody to send to
            self._stop.set()

    def _error(self, message: str) -> None:
        self._post({"type": "error", "message": message})

    def _state_message(self) -> dict:
        return {"type": "state", "scene": self.scene, "model": self.model_name,
                "color": self.color, "speed": self.speed, "paused": self.paused,
                "truth": self.show_truth}

    def _load_scene(self) -> None:
        from isotrack import Simulation

        src = self.catalog.scenes[self.scene]
        self.sim = Simulation.from_scene(src, spacing=self.catalog.spacing, solver=self.catalog.solver)
        self.epoch += 1
        self._release_drag = False
        p = self.sim.params
        self._trackers = {}  # by model name: one Tracker per model, built on first use
        origin, dx, shape = self._tracker().grid
        self._post({
            "type": "scene", "name": self.scene, "epoch": self.epoch, "n": len(self.sim),
            "domain": list(p.domain), "open": bool(p.open), "d": p.d, "h": p.h,
            "R": p.r_zb, "radius": p.radius, "frame_dt": p.frame_dt,
            "grid": {"origin": list(origin), "dx": dx, "shape": list(shape)},
            "obstacles": [np.round(np.asarray(o, dtype=float), 5).tolist()
                          for o in self.sim.obstacles],
        })

    def _tracker(self):
        """The tracker of the current scene and model (the one pipeline, design.md §1)."""
        import warnings

        from isotrack import Tracker
        from isotrack.tracker import SolverMismatchWarning

        tr = self._trackers.get(self.model_name)
        if tr is None:
            # A model trained on another solver's frames still draws (a paper model, trained
            # on WCSPH frames, or the built-in one, trained on WCSPH's and PBF's, on the
            # viewer's FLIP): say so in the server's log, not as a Python warning.
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", SolverMismatchWarning)
                tr = Tracker(self.sim.params, self.catalog.models.get(self.model_name))
            for w in caught:
                log.warning("model %s: %s", self.model_name, w.message)
            self._trackers[self.model_name] = tr
        return tr

    def _apply(self, cmd: dict) -> bool:
        """Apply one command; True when the current frame must be drawn again."""
        t = cmd["type"]
        if t == "pause":
            self.paused = True
        elif t == "play":
            self.paused = False
        elif t == "step":
            self._step_once = True
            return False
        elif t == "speed":
            self.speed = cmd["value"]
            self._post(self._state_message())
            return False
        elif t == "drag":
            x0, y0, x1, y1 = self.sim.params.domain
            self.sim.set_drag(min(max(cmd["x"], x0 - 1), x1 + 1),
                              min(max(cmd["y"], y0 - 1), y1 + 1))
            self._release_drag = False
            return False
        elif t == "drag_end":
            # Cleared after the next step, so a drag shorter than one frame still acts.
            self._release_drag = True
            return False
        elif t == "reset":
            self._load_scene()
        elif t == "scene":
            self.scene = cmd["name"]
            self._load_scene()
        elif t == "model":
            self.model_name = cmd["name"]
        elif t == "color":
            self.color = cmd["by"]
        elif t == "layers":
            self.show_truth = cmd["truth"]
        self._post(self._state_message())
        return True

    def _frame(self, sim_ms: float) -> bytes:
        sim = self.sim
        pos = sim.positions
        tracker = self._tracker()
        # φ_i colours the particles without a model or by choice, and gives the paper
        # model's RMSE; the ground-truth isoline only when the page shows it.
        need_phi = (self.show_truth or self.color == "phi" or tracker.model is None
                    or tracker.method != "splat")
        out = tracker.frame(sim, phi=need_phi, truth=self.show_truth)
        t = out.times
        phi, phi_hat = out.phi, out.phi_hat
        truth: list[np.ndarray] = out.truth or []
        learned: list[np.ndarray] = out.learned or []
        rmse = math.nan
        flags = 0
        if phi_hat is not None and tracker.method == "splat":
            # A model of the surface distance predicts s_i / d, not φ_i: shown in metres, and
            # no RMSE against φ_i (they are different quantities).
            phi_hat = phi_hat * sim.params.d
            flags |= protocol.FLAG_HAS_MODEL
        elif phi_hat is not None:
            rmse = float(np.sqrt(np.mean((phi - phi_hat) ** 2))) if len(phi) else math.nan
            flags |= protocol.FLAG_HAS_MODEL
        if phi_hat is not None and (self.color == "phi_hat" or phi is None):
            values = phi_hat
            flags |= protocol.FLAG_VALUE_IS_PHI_HAT
        else:
            values = phi
        if self.paused:
            flags |= protocol.FLAG_PAUSED
        active = sim.active
        ms = (sim_ms, (t["features"] + t["inference"]) * 1e3, t["reconstruct"] * 1e3,
              t["learned_contour"] * 1e3,
              (t["index"] + t["phi"] + t["truth_grid"] + t["truth_contour"]) * 1e3,
              self._encode_ms)
        f = Frame(pos, values, active, truth, learned, epoch=self.epoch, frame=sim.frame,
                  seq=self.seq, time=sim.time, flags=flags, ms=ms, rmse=rmse)
        t5 = time.perf_counter()
        data = protocol.encode_frame(f)
        self._encode_ms = (time.perf_counter() - t5) * 1e3
        n_active = int(np.count_nonzero(active))
        with self._lock:
            self.max_active = max(self.max_active, n_active)
            self._snapshot = {
                "epoch": self.epoch, "frame": int(sim.frame), "time": float(sim.time),
                "scene": self.scene, "model": self.model_name, "paused": self.paused,
                "truth": self.show_truth,
                "positions": np.array(pos), "velocities": np.array(sim.velocities),
                "active": n_active, "max_active": self.max_active, "rmse": rmse,
                "seq": self.seq, "bytes": len(data), "ms": dict(zip(protocol.STAGES, ms,
                                                                     strict=True)),
            }
        self.seq += 1
        return data

    def _publish(self, data: bytes) -> None:
        """Hand a frame to the sender; wait until the previous one went out (flow control)."""
        while not self._sent.wait(0.1):
            if self._stop.is_set():
                return
        if self._stop.is_set():
            return
        self._sent.clear()
        self._post(data)

    def _run(self) -> None:
        try:
            self._load_scene()
            self._post(self._state_message())
            self._publish(self._frame(0.0))
            next_due = time.perf_counter()
            while not self._stop.is_set():
                self._wake.clear()  # before draining, so a later command wakes us again
                self._step_once = False
                redraw = False
                try:
                    while True:
                        with self._lock:
                            cmd = self._commands.popleft() if self._commands else None
                        if cmd is None:
                            break
                        redraw |= self._apply(cmd)
                    if self._stop.is_set():
                        break
                    now = time.perf_counter()
                    playing = not self.paused
                    due = playing and now >= next_due
                    if not (due or self._step_once or redraw):
                        self._wake.wait(next_due - now if playing else 0.25)
                        continue
                    sim_ms = 0.0
                    k = max(1, int(self.speed)) if due else 1
                    if due or self._step_once:
                        t0 = time.perf_counter()
                        self.sim.step_frame(k)
                        sim_ms = (time.perf_counter() - t0) * 1e3
                        if self._release_drag:
                            self.sim.clear_drag()
                            self._release_drag = False
                    self._publish(self._frame(sim_ms))
                    if due:  # pace: k frames of simulated time per k·frame_dt/speed of wall time
                        next_due = max(next_due + k * self.sim.params.frame_dt / self.speed,
                                       time.perf_counter() - 0.1)
                    elif not playing:
                        next_due = time.perf_counter()
                except (RuntimeError, ValueError) as e:
                    self.paused = True
                    self._error(f"simulation stopped: {str(e).splitlines()[0]}")
                    self._post(self._state_message())
        except Exception as e:  # noqa: BLE001 - report, never kill the server
            log.exception("viewer session %d failed", self.id)
            self._error(f"internal error: {type(e).__name__}")
        finally:
            self.sim = None
            try:
                self.loop.call_soon_threadsafe(self._finish)
            except RuntimeError:
                pass

    def _finish(self) -> None:
        if not self.done.done():
            self.done.set_result(None)


# --- the app -----------------------------------------------------------------------------


def _host_only(hostport: str) -> str:
    h = hostport.strip().lower()
    if h.startswith("["):
        return h[1:].split("]", 1)[0]
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


class _GuardMiddleware:
    """Host-header check (DNS rebinding) and security headers on every HTTP response."""

    HEADERS = [
        (b"content-security-policy",
         b"default-src 'self'; connect-src 'self'; img-src 'self' data:; "
         b"style-src 'self'; script-src 'self'; frame-ancestors 'none'; base-uri 'none'"),
        (b"x-content-type-options", b"nosniff"),
        (b"referrer-policy", b"no-referrer"),
        (b"cache-control", b"no-cache"),
    ]

    def __init__(self, app, allowed_hosts):
        self.app = app
        self.state = app.state  # app.state.sessions / .catalog, for tests
        self.allowed = None if allowed_hosts is None or "*" in allowed_hosts else {
            h.lower().strip("[]") for h in allowed_hosts}

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        host = _host_only(headers.get(b"host", b"").decode("latin-1"))
        if self.allowed is not None and host not in self.allowed:
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008, "reason": "bad host"})
                return
            await send({"type": "http.response.start", "status": 400,
                        "headers": [(b"content-type", b"text/plain")]})
            await send({"type": "http.response.body", "body": b"invalid host header"})
            return
        if scope["type"] == "websocket":
            return await self.app(scope, receive, send)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                message = dict(message)
                message["headers"] = list(message.get("headers", [])) + self.HEADERS
            await send(message)

        return await self.app(scope, receive, send_with_headers)


def origin_allowed(origin: str | None, host: str | None, allowed_origins) -> bool:
    """A WebSocket Origin is fine when absent (not a browser), the page's own host:port, or
    listed in `allowed_origins` (exact "scheme://host:port")."""
    if origin is None:
        return True
    o = origin.strip().rstrip("/").lower()
    if o in {a.strip().rstrip("/").lower() for a in (allowed_origins or ())}:
        return True
    parts = urlsplit(o)
    if parts.scheme not in ("http", "https") or not parts.netloc or host is None:
        return False
    return parts.netloc == host.strip().lower()


def create_app(scene: str | Path = "pool_mouse", model=None, models_dir=None,
               allowed_origins=None, *, spacing: float | None = None, debug: bool = False,
               allowed_hosts=LOOPBACK_HOSTS, solver: str | None = None):
    """The viewer as a Starlette app.

    scene: built-in name or TOML path to start with; model: a model file path (or a loaded
    `isotrack.Model`) to start with; models_dir: a directory whose `*.safetensors` models the
    client may pick by name; allowed_origins: extra WebSocket origins ("http://host:port");
    spacing: particle spacing d (m) overriding every scene's; solver: "wcsph", "pbf" or "flip"
    overriding every scene's `[physics] solver`; debug: add `GET /debug/state`
    (last frame of every session, for tests); allowed_hosts: Host header names accepted
    ("*" for any). The live sessions are in `app.state.sessions`.
    """
    from starlette.applications import Starlette
    from starlette.responses import FileResponse, JSONResponse
    from starlette.routing import Mount, Route, WebSocketRoute
    from starlette.staticfiles import StaticFiles
    from starlette.websockets import WebSocketDisconnect

    catalog = Catalog(scene, model, models_dir, spacing, solver)
    if solver is not None:  # refuse a bad name now, not when the first page connects
        from isotrack.scenes import scene_text, with_solver

        with_solver(scene_text(catalog.scenes[catalog.start_scene]), solver)
    sessions: set[Session] = set()

    async def index(request):
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    async def debug_state(request):
        out = []
        for s in sorted(sessions, key=lambda s: s.id):
            snap = s.snapshot()
            if snap is None:
                continue
            snap["positions"] = snap["positions"].round(6).tolist()
            snap["velocities"] = snap["velocities"].round(6).tolist()
            snap["rmse"] = None if math.isnan(snap["rmse"]) else snap["rmse"]
            snap["id"] = s.id
            snap["frames_sent"] = s.frames_sent
            out.append(snap)
        return JSONResponse({"sessions": out})

    async def ws_endpoint(websocket):
        origin = websocket.headers.get("origin")
        if not origin_allowed(origin, websocket.headers.get("host"), allowed_origins):
            await websocket.close(code=1008, reason="origin not allowed")
            return
        await websocket.accept()
        if len(sessions) >= MAX_SESSIONS:
            await websocket.send_json({"type": "error", "message": "too many viewers"})
            await websocket.close(code=1013)
            return
        loop = asyncio.get_running_loop()
        session = Session(catalog, loop)
        sessions.add(session)
        await websocket.send_json({
            "type": "hello", "version": protocol.VERSION, "scenes": list(catalog.scenes),
            "models": catalog.model_names(), "scene": session.scene,
            "model": session.model_name, "color": session.color, "speed": session.speed,
            "speed_range": list(protocol.SPEED_RANGE), "stages": list(protocol.STAGES),
            "paused": session.paused, "max_message_bytes": protocol.MAX_MESSAGE_BYTES,
        })

        async def sender():
            while True:
                item = await session.out.get()
                if isinstance(item, bytes):
                    await websocket.send_bytes(item)
                    session.frame_sent()
                else:
                    await websocket.send_json(item)

        send_task = asyncio.create_task(sender())
        session.start()
        try:
            while True:
                msg = await websocket.receive()
                if msg["type"] == "websocket.disconnect":
                    break
                try:
                    if msg.get("bytes") is not None:
                        raise CommandError("binary messages are not accepted; send JSON text")
                    cmd = protocol.parse_command(msg.get("text") or "", list(catalog.scenes),
                                                 catalog.model_names())
                    session.command(cmd)
                except CommandError as e:
                    session.post_text_now({"type": "error", "message": str(e)})
                if send_task.done():
                    break
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            session.stop()
            send_task.cancel()
            try:
                await send_task
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 - the socket is gone
                pass
            await session.done
            sessions.discard(session)

    routes = [
        Route("/", index),
        WebSocketRoute("/ws", ws_endpoint),
        Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
    ]
    if debug:
        routes.append(Route("/debug/state", debug_state))
    app = Starlette(routes=routes)
    app.state.sessions = sessions
    app.state.catalog = catalog
    return _GuardMiddleware(app, allowed_hosts)


class BackgroundServer:
    """A uvicorn server for `app` in a daemon thread (tests, measurements); a context manager.

    port 0 picks a free ephemeral port; `url` is the page's address once started.
    """

    def __init__(self, app, host: str = "127.0.0.1", port: int = 0):
        import uvicorn

        self.config = uvicorn.Config(app, host=host, port=port, log_level="warning",
                                     ws="websockets-sansio", ws_max_size=64 * 1024,
                                     lifespan="off")
        self.server = uvicorn.Server(self.config)
        self.thread = threading.Thread(target=self.server.run, name="isotrack-viewer-http",
                                       daemon=True)
        self.host, self.port = host, port

    def start(self, timeout: float = 10.0) -> BackgroundServer:
        self.thread.start()
        t_end = time.monotonic() + timeout
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > t_end:
                raise RuntimeError("viewer server did not start")
            time.sleep(0.01)
        self.port = self.server.servers[0].sockets[0].getsockname()[1]
        return self

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)

    def __enter__(self) -> BackgroundServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def serve(scene="pool_mouse", model=None, host: str = "127.0.0.1", port: int = 8765,
          models_dir=None, *, spacing: float | None = None, allowed_origins=None,
          solver: str | None = VIEWER_SOLVER) -> None:
    """Run the viewer with uvicorn until interrupted; prints the URL to open. `solver`: "flip"
    (the default, VIEWER_SOLVER), "pbf" or "wcsph" for every scene, None for each scene's
    own."""
    import uvicorn

    loopback = host in LOOPBACK_HOSTS
    app = create_app(scene, model, models_dir, allowed_origins, spacing=spacing, solver=solver,
                     allowed_hosts=LOOPBACK_HOSTS if loopback else ("*",))
    shown = f"[{host}]" if ":" in host else host
    print(f"isotrack viewer: http://{shown}:{port}/  (Ctrl-C to stop)", flush=True)
    uvicorn.run(app, host=host, port=port, log_level="warning", ws="websockets-sansio",
                ws_max_size=64 * 1024, lifespan="off")


def register(subparsers) -> None:
    """Add `isotrack view` to the CLI's subparsers."""
    from isotrack.cliargs import positive_float, positive_int

    p = subparsers.add_parser("view", help="interactive viewer in the browser (SPH + isolines)")
    p.add_argument("--scene", default="pool_mouse",
                   help="built-in scene name or scene TOML path (default pool_mouse)")
    p.add_argument("--model", default="default",
                   help="model file (.safetensors) to start with; 'default' (the default): the built-in "
                        "learned surface (isotrack.DEFAULT_MODEL); 'none': the ground truth alone")
    p.add_argument("--models-dir", type=Path, default=None,
                   help="directory of model files the page may choose from")
    p.add_argument("--spacing", type=positive_float, default=None,
                   help="particle spacing d in metres (overrides the scene's resolution)")
    p.add_argument("--solver", choices=SOLVER_CHOICES, default=VIEWER_SOLVER,
                   help=f"time integrator for every scene (default {VIEWER_SOLVER}: real time at the "
                        "paper's scale; 'scene': each scene's own [physics] solver)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=positive_int, default=8765, help="port (default 8765)")
    p.set_defaults(func=_cmd_view)


def solver_arg(choice: str) -> str | None:
    """The `--solver` choice as `create_app` takes it ("scene" → None: each scene's own)."""
    return None if choice == "scene" else choice


def model_arg(choice: str) -> Path | None:
    """The `--model` choice as a path: 'default' → the built-in model, 'none' → None."""
    from isotrack import DEFAULT_MODEL

    if choice == "default":
        return DEFAULT_MODEL
    return None if choice == "none" else Path(choice)


def _cmd_view(args) -> int:
    if args.port > 65535:
        raise ValueError(f"port must be at most 65535, got {args.port}")
    serve(args.scene, model_arg(args.model), host=args.host, port=args.port, models_dir=args.models_dir,
          spacing=args.spacing, solver=solver_arg(args.solver))
    return 0
