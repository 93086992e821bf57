"""Viewer server without a browser: the binary frame format, command validation, the
WebSocket session lifecycle (errors keep the stream alive, several clients, no leaked
threads on disconnect) and the security checks (Origin, Host, static files, loopback bind).

A real uvicorn server runs on 127.0.0.1 with an ephemeral port; clients are the `websockets`
library's sync client. Scenes run at spacing 0.04 m (about 350 particles) to stay fast.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct
import threading
import time
from pathlib import Path

import isotrack
import numpy as np
import pytest
from isotrack.modelfile import save_model
from isotrack.viewer import protocol, server
from isotrack.viewer.protocol import CommandError, Frame, decode_frame, encode_frame
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

SPACING = 0.04
RADIUS = 0.5 * SPACING


def save_constant_model(path, phi: float, offset_c: float):
    """A model predicting φ̂ ≡ `phi` (m): the library's constant baseline, as a file."""
    return isotrack.constant_model(phi, offset_c).save(path)


def save_random_model(path, seed=0):
    """A 5-64-32-1 model with random weights (predictions are meaningless, timings real)."""
    rng = np.random.default_rng(seed)
    sizes = [5, 64, 32, 1]
    tensors = {}
    for k in range(3):
        tensors[f"layers.{k}.weight"] = rng.normal(0, 0.3, (sizes[k + 1], sizes[k]))
        tensors[f"layers.{k}.bias"] = np.zeros(sizes[k + 1])
    return save_model(
        path, "proposed", tensors, layers=sizes, activation="leaky_relu", negative_slope=0.01,
        features=["x", "y", "p", "rho", "N"], feature_mean=[1.0, 0.3, 0.0, 1000.0, 15.0],
        feature_std=[0.5, 0.2, 50.0, 30.0, 5.0], target_mean=-0.009, target_std=0.002,
        offset_c=0.0, training={"test": True},
    )


@pytest.fixture(scope="module")
def models_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    save_constant_model(d / "constant.safetensors", -RADIUS, -0.25 * SPACING)
    save_random_model(d / "random.safetensors")
    (d / "broken.safetensors").write_bytes(b"not a model")
    return d


@pytest.fixture(scope="module")
def live(models_dir):
    app = server.create_app("pool_mouse", model=models_dir / "constant.safetensors",
                            models_dir=models_dir, spacing=SPACING, debug=True,
                            allowed_origins=["http://allowed.example:9999"])
    with server.BackgroundServer(app) as srv:
        srv.app = app
        yield srv


def ws_url(srv) -> str:
    return f"ws://127.0.0.1:{srv.port}/ws"


class Client:
    """A sync WebSocket client that sorts incoming messages into frames and JSON."""

    def __init__(self, srv, **kw):
        self._cm = connect(ws_url(srv), **kw)
        self.ws = self._cm.__enter__()
        self.texts: list[dict] = []

    def next_frame(self, timeout=10.0) -> Frame:
        t_end = time.monotonic() + timeout
        while True:
            m = self.ws.recv(timeout=max(0.01, t_end - time.monotonic()))
            if isinstance(m, bytes):
                self.last_bytes = len(m)
                return decode_frame(m)
            self.texts.append(json.loads(m))

    def next_text(self, kind: str, timeout=10.0) -> dict:
        for i, t in enumerate(self.texts):
            if t["type"] == kind:
                return self.texts.pop(i)
        t_end = time.monotonic() + timeout
        while True:
            m = self.ws.recv(timeout=max(0.01, t_end - time.monotonic()))
            if isinstance(m, str):
                t = json.loads(m)
                if t["type"] == kind:
                    return t
                self.texts.append(t)

    def state_where(self, timeout=10.0, kind="state", **want) -> dict:
        """The next `kind` message whose fields equal `want`."""
        t_end = time.monotonic() + timeout
        while True:
            st = self.next_text(kind, timeout=max(0.01, t_end - time.monotonic()))
            if all(st.get(k) == v for k, v in want.items()):
                return st

    def send(self, obj) -> None:
        self.ws.send(obj if isinstance(obj, str | bytes) else json.dumps(obj))

    def close(self) -> None:
        self._cm.__exit__(None, None, None)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def viewer_threads() -> list[str]:
    return [t.name for t in threading.enumerate()
            if t.name.startswith("isotrack-viewer-") and t.name != "isotrack-viewer-http"]


def wait_for(cond, timeout=10.0, what="condition"):
    t_end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


# --- the binary frame --------------------------------------------------------------------


@pytest.mark.parametrize("n", [0, 1, 5, 1400])
def test_frame_round_trip_preserves_every_field(n):
    rng = np.random.default_rng(n)
    f = Frame(
        positions=rng.random((n, 2), dtype=np.float32),
        values=rng.normal(size=n).astype(np.float32),
        active=(rng.random(n) < 0.3).astype(np.uint8),
        truth_lines=[rng.random((k, 2)) for k in (3, 7)],
        learned_lines=[] if n % 2 else [rng.random((4, 2))],
        epoch=3, frame=12345, seq=99, time=1.25,
        flags=protocol.FLAG_HAS_MODEL | protocol.FLAG_PAUSED,
        ms=(1.5, 2.5, 3.5, 4.5, 5.5, 6.5), rmse=0.00123,
    )
    data = encode_frame(f)
    assert len(data) % 4 == 0, "every array must stay 4-byte aligned"
    g = decode_frame(data)
    np.testing.assert_array_equal(g.positions, f.positions)
    np.testing.assert_array_equal(g.values, f.values)
    np.testing.assert_array_equal(g.active, f.active)
    assert len(g.truth_lines) == 2 and len(g.learned_lines) == len(f.learned_lines)
    for a, b in zip(g.truth_lines + g.learned_lines, f.truth_lines + f.learned_lines, strict=True):
        np.testing.assert_array_equal(a, b.astype(np.float32))
    assert (g.epoch, g.frame, g.seq, g.time, g.flags) == (3, 12345, 99, 1.25, f.flags)
    np.testing.assert_allclose(g.ms, f.ms)
    assert g.rmse == pytest.approx(0.00123)


def test_frame_header_matches_the_documented_offsets():
    f = Frame(np.zeros((2, 2), np.float32), np.zeros(2, np.float32), np.ones(2, np.uint8),
              epoch=7, frame=8, seq=9, time=2.5, flags=protocol.FLAG_VALUE_IS_PHI_HAT,
              rmse=math.nan)
    data = encode_frame(f)
    assert protocol.HEADER_SIZE == 80 and data[:4] == b"ISOT"
    u32 = lambda o: int.from_bytes(data[o : o + 4], "little")  # noqa: E731
    assert int.from_bytes(data[4:6], "little") == protocol.VERSION
    assert int.from_bytes(data[6:8], "little") == protocol.FLAG_VALUE_IS_PHI_HAT
    assert (u32(8), u32(12), u32(16), u32(32)) == (7, 8, 9, 2)
    assert np.frombuffer(data, "<f8", 1, 24)[0] == 2.5
    assert math.isnan(np.frombuffer(data, "<f4", 1, 76)[0])
    # 2 positions, 2 values, 2 active bytes + 2 padding, two empty offset tables
    assert len(data) == 80 + 16 + 8 + 4 + 4 + 4


def test_decode_rejects_corrupt_frames():
    data = encode_frame(Frame(np.zeros((3, 2), np.float32), np.zeros(3, np.float32),
                              np.zeros(3, np.uint8), truth_lines=[np.zeros((2, 2))]))
    with pytest.raises(ValueError, match="magic"):
        decode_frame(b"XXXX" + data[4:])
    with pytest.raises(ValueError, match="bytes"):
        decode_frame(data[:-4])
    with pytest.raises(ValueError, match="short"):
        decode_frame(data[:10])


# --- command validation ------------------------------------------------------------------

SCENES, MODELS = ["pool_mouse", "dam_break"], ["none", "constant"]


@pytest.mark.parametrize("text, expected", [
    ('{"type": "drag", "x": 0.5, "y": 1}', {"type": "drag", "x": 0.5, "y": 1.0}),
    ('{"type": "drag_end"}', {"type": "drag_end"}),
    ('{"type": "speed", "value": 2}', {"type": "speed", "value": 2.0}),
    ('{"type": "scene", "name": "dam_break"}', {"type": "scene", "name": "dam_break"}),
    ('{"type": "model", "name": "none"}', {"type": "model", "name": "none"}),
    ('{"type": "color", "by": "phi"}', {"type": "color", "by": "phi"}),
    ('{"type": "layers", "truth": false}', {"type": "layers", "truth": False}),
])
def test_valid_commands_parse_to_typed_fields(text, expected):
    assert protocol.parse_command(text, SCENES, MODELS) == expected


@pytest.mark.parametrize("text, reason", [
    ("not json", "not valid JSON"),
    ("[1, 2]", "JSON object"),
    ('{"x": 1}', "unknown message type"),
    ('{"type": "explode"}', "unknown message type"),
    ('{"type": 5}', "unknown message type"),
    ('{"type": "pause", "extra": 1}', "unexpected field"),
    ('{"type": "drag", "x": 1}', "missing field"),
    ('{"type": "drag", "x": "1", "y": 0}', "must be a number"),
    ('{"type": "drag", "x": true, "y": 0}', "must be a number"),
    ('{"type": "drag", "x": NaN, "y": 0}', "non-finite"),
    ('{"type": "drag", "x": Infinity, "y": 0}', "non-finite"),
    ('{"type": "drag", "x": 1e400, "y": 0}', "finite"),
    ('{"type": "drag", "x": 1' + "0" * 400 + ', "y": 0}', "finite"),
    ('{"type": "speed", "value": 100}', "speed"),
    ('{"type": "speed", "value": 0}', "speed"),
    ('{"type": "scene", "name": "../../etc/passwd"}', "unknown scene"),
    ('{"type": "scene", "name": "/work/main/python/isotrack/scenes/train.toml"}', "unknown scene"),
    ('{"type": "scene", "name": ["pool_mouse"]}', "must be a string"),
    ('{"type": "model", "name": "/tmp/evil.safetensors"}', "unknown model"),
    ('{"type": "color", "by": "velocity"}', "color"),
    ('{"type": "layers", "truth": 0}', "true or false"),
    ('{"type": "layers", "truth": "no"}', "true or false"),
    ('{"type": "layers"}', "missing field"),
    ("[" * 5000, "larger than"),
    ("[" * 3000 + "]" * 3 , "not valid JSON"),
    ('{"type": "pause", "pad": "' + "x" * 5000 + '"}', "larger than"),
    (b'{"type": "pause"}', "binary"),
])
def test_invalid_commands_are_rejected_with_a_reason(text, reason):
    with pytest.raises(CommandError, match=reason):
        protocol.parse_command(text, SCENES, MODELS)


# --- the live server ---------------------------------------------------------------------


def test_server_streams_binary_frames_with_both_isolines_and_stats(live):
    with Client(live) as c:
        hello = c.next_text("hello")
        assert hello["scene"] == "pool_mouse" and hello["model"] == "constant"
        assert set(hello["models"]) == {"none", "constant", "random"}, "broken model skipped"
        assert "pool_mouse" in hello["scenes"] and hello["stages"] == list(protocol.STAGES)
        sc = c.next_text("scene")
        frames = [c.next_frame() for _ in range(4)]
    n = sc["n"]
    assert n > 100
    assert [f.frame for f in frames] == list(range(frames[0].frame, frames[0].frame + 4))
    f = frames[-1]
    assert f.positions.shape == (n, 2) and f.values.shape == (n,) and f.active.shape == (n,)
    assert f.flags & protocol.FLAG_HAS_MODEL and f.flags & protocol.FLAG_VALUE_IS_PHI_HAT
    np.testing.assert_allclose(f.values, -RADIUS)  # the constant model's φ̂
    assert f.truth_lines and f.learned_lines
    assert 0 < f.rmse < SPACING
    assert f.ms[0] > 0 and all(m >= 0 for m in f.ms)
    x0, y0, x1, y1 = sc["domain"]
    allv = np.concatenate(f.truth_lines)
    # The isolines lie on the tracker's grid: the tank and R beyond its walls.
    m = sc["R"] + 1e-6
    assert (allv[:, 0] >= x0 - m).all() and (allv[:, 0] <= x1 + m).all()
    assert allv[:, 0].min() < x0  # the isoline of the fluid on the wall closes outside it


def test_bad_messages_get_an_error_and_the_stream_goes_on(live):
    bad = ["garbage", '{"type": "nope"}', '{"type": "drag", "x": NaN, "y": 0}',
           '{"type": "scene", "name": "../server.py"}', "x" * 10000, b"\x00\x01binary",
           '{"type": "model", "name": "../../etc/passwd"}']
    with Client(live) as c:
        first = c.next_frame()
        for m in bad:
            c.send(m)
        errors = [c.next_text("error") for _ in bad]
        assert all(isinstance(e["message"], str) and e["message"] for e in errors)
        later = c.next_frame()
        later = c.next_frame()
        assert later.frame > first.frame, "still streaming after bad messages"
        c.send({"type": "pause"})
        c.state_where(paused=True)


def test_commands_pause_step_reset_scene_model_color(live):
    with Client(live) as c:
        c.next_frame()
        c.send({"type": "pause"})
        c.state_where(paused=True)
        f = c.next_frame()  # the redraw of the paused frame
        while not f.flags & protocol.FLAG_PAUSED:
            f = c.next_frame()
        c.send({"type": "step"})
        g = c.next_frame()
        assert g.frame == f.frame + 1, "step advances exactly one frame"
        with pytest.raises(TimeoutError):
            c.next_frame(timeout=0.5)  # paused: nothing more comes
        c.send({"type": "color", "by": "phi"})
        h = c.next_frame()
        assert not h.flags & protocol.FLAG_VALUE_IS_PHI_HAT and h.frame == g.frame
        c.send({"type": "model", "name": "none"})
        h = c.next_frame()
        assert not h.flags & protocol.FLAG_HAS_MODEL and not h.learned_lines
        assert math.isnan(h.rmse)
        c.send({"type": "reset"})
        r = c.next_frame()
        assert r.frame == 0 and r.epoch == h.epoch + 1
        c.send({"type": "scene", "name": "dam_break"})
        sc = c.state_where(kind="scene", name="dam_break")
        s = c.next_frame()
        assert sc["name"] == "dam_break" and s.frame == 0 and s.epoch == r.epoch + 1
        assert s.positions.shape[0] == sc["n"]
        c.send({"type": "speed", "value": 2.0})
        c.send({"type": "play"})
        c.state_where(speed=2.0, paused=False)
        a = c.next_frame()
        b = c.next_frame()
        assert b.frame - a.frame == 2, "speed 2 steps two frames per update"


def test_a_hidden_ground_truth_is_not_computed_and_comes_back_when_shown(live):
    with Client(live) as c:
        c.next_frame()
        c.send({"type": "pause"})
        c.state_where(paused=True)
        shown = c.next_frame()
        c.send({"type": "layers", "truth": False})
        c.state_where(truth=False)
        hidden = c.next_frame()  # the paused frame drawn again, without the ground truth
        assert hidden.frame == shown.frame and shown.truth_lines
        assert not hidden.truth_lines and hidden.learned_lines
        assert hidden.values.shape == shown.values.shape
        c.send({"type": "color", "by": "phi"})  # φ_i is still there when asked for
        by_phi = c.next_frame()
        while by_phi.flags & protocol.FLAG_VALUE_IS_PHI_HAT:
            by_phi = c.next_frame()
        assert np.isfinite(by_phi.values).all() and not by_phi.truth_lines
        c.send({"type": "layers", "truth": True})
        c.state_where(truth=True)
        again = c.next_frame()
        assert again.frame == shown.frame
        assert len(again.truth_lines) == len(shown.truth_lines)
        np.testing.assert_array_equal(np.concatenate(again.truth_lines),
                                      np.concatenate(shown.truth_lines))


def test_drag_messages_push_particles(live):
    with Client(live) as c:
        c.next_frame()
        for k in range(30):
            c.send({"type": "drag", "x": 0.3 + 0.04 * k, "y": 0.15})
            f = c.next_frame()
            if f.active.any():
                break
        assert f.active.any(), "particles near the drag get active = 1"
        c.send({"type": "drag_end"})
        for _ in range(3):
            f = c.next_frame()
        assert not f.active.any()
        # A drag shorter than one frame (down, move, up before the step) still acts.
        c.send({"type": "pause"})
        while not f.flags & protocol.FLAG_PAUSED:
            f = c.next_frame()
        c.send({"type": "drag", "x": 0.5, "y": 0.15})
        c.send({"type": "drag", "x": 0.6, "y": 0.15})
        c.send({"type": "drag_end"})
        c.send({"type": "step"})
        g = c.next_frame()
        assert g.frame == f.frame + 1 and g.active.any()


def test_frames_are_paced_by_speed_and_drags_do_not_speed_them_up(live):
    with Client(live) as c:
        c.next_frame()
        c.send({"type": "speed", "value": 0.05})  # 3 frames per wall-clock second
        c.state_where(speed=0.05)
        c.next_frame()
        first = c.next_frame()
        t_end = time.monotonic() + 1.0
        seen = [first.frame]
        while time.monotonic() < t_end:
            c.send({"type": "drag", "x": 1.0, "y": 0.5})
            try:
                seen.append(c.next_frame(timeout=0.02).frame)
            except TimeoutError:
                pass
        assert seen[-1] - first.frame <= 5, seen


def test_a_second_client_keeps_being_served(live):
    with Client(live) as a, Client(live) as b:
        fa, fb = a.next_frame(), b.next_frame()
        a.send({"type": "pause"})
        for _ in range(3):
            gb = b.next_frame()
        assert gb.frame > fb.frame, "pausing one client does not pause the other"
        a.close()
        for _ in range(3):
            hb = b.next_frame()
        assert hb.frame > gb.frame
        assert fa.positions.shape == fb.positions.shape


@pytest.mark.parametrize("abrupt", [False, True], ids=["close", "reset"])
def test_disconnect_mid_stream_stops_the_worker_and_leaks_no_threads(live, abrupt):
    wait_for(lambda: not live.app.state.sessions and not viewer_threads(), what="idle server")
    baseline = threading.active_count()
    if abrupt:  # a raw-socket client that reads some frames, then drops the TCP connection
        sock = socket.create_connection(("127.0.0.1", live.port), timeout=5)
        sock.sendall(
            f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{live.port}\r\nUpgrade: websocket\r\n"
            "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n".encode()
        )
        got = b""
        while len(got) < 30000:
            got += sock.recv(65536)
        assert got.startswith(b"HTTP/1.1 101")
        wait_for(lambda: len(viewer_threads()) == 1, what="the worker thread")
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        sock.close()  # RST, no closing handshake
    else:
        c = Client(live)
        for _ in range(3):
            c.next_frame()
        assert len(viewer_threads()) == 1 and len(live.app.state.sessions) == 1
        c.close()
    wait_for(lambda: not viewer_threads(), what="worker thread to end")
    wait_for(lambda: not live.app.state.sessions, what="session to be dropped")
    wait_for(lambda: threading.active_count() == baseline, what="thread count back to baseline")


# --- security ----------------------------------------------------------------------------


def test_bad_origin_is_rejected_and_own_origins_accepted(live):
    with pytest.raises(InvalidStatus) as e:
        with connect(ws_url(live), origin="http://evil.example"):
            pass
    assert e.value.response.status_code == 403
    with pytest.raises(InvalidStatus):
        with connect(ws_url(live), origin="null"):
            pass
    for origin in (f"http://127.0.0.1:{live.port}", "http://allowed.example:9999"):
        with Client(live, origin=origin) as c:
            c.next_frame()


def test_bad_origin_closes_with_policy_violation_code_1008(models_dir):
    """At the ASGI level the refusal is websocket.close with code 1008 (uvicorn turns a
    close before accept into an HTTP 403 for the handshake)."""
    app = server.create_app("pool_mouse", spacing=SPACING)
    sent = []

    async def run(headers):
        sent.clear()
        scope = {"type": "websocket", "path": "/ws", "raw_path": b"/ws", "root_path": "",
                 "scheme": "ws", "query_string": b"", "headers": headers,
                 "client": ("127.0.0.1", 1), "server": ("127.0.0.1", 8765), "subprotocols": [],
                 "asgi": {"version": "3.0"}}
        msgs = [{"type": "websocket.connect"}]

        async def receive():
            return msgs.pop(0) if msgs else {"type": "websocket.disconnect", "code": 1000}

        async def send(m):
            sent.append(m)

        await app(scope, receive, send)

    asyncio.run(run([(b"host", b"127.0.0.1:8765"), (b"origin", b"http://evil.example")]))
    assert sent and sent[0]["type"] == "websocket.close" and sent[0]["code"] == 1008
    asyncio.run(run([(b"host", b"evil.example:8765"), (b"origin", b"http://evil.example:8765")]))
    assert sent[0]["type"] == "websocket.close" and sent[0]["code"] == 1008, "DNS rebinding"


def raw_get(port: int, target: str, host: str | None = None) -> tuple[int, bytes]:
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        h = host or f"127.0.0.1:{port}"
        s.sendall(f"GET {target} HTTP/1.1\r\nHost: {h}\r\nConnection: close\r\n\r\n".encode())
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    status = int(data.split(b" ", 2)[1])
    return status, data


@pytest.mark.parametrize("target", [
    "/static/../server.py", "/static/%2e%2e/server.py", "/static/..%2fserver.py",
    "/static/%2e%2e%2fserver.py", "/static/..%5cserver.py", "/static/....//server.py",
    "/static/%252e%252e/server.py", "/static//work/main/python/isotrack/viewer/server.py",
    "/static/../../scenes/pool_mouse.toml", "/server.py", "/../server.py",
    "/static/%2e%2e/%2e%2e/__init__.py", "/static/",
])
def test_path_traversal_gives_404(live, target):
    status, body = raw_get(live.port, target)
    assert status == 404, (target, status)
    assert b"create_app" not in body and b"import" not in body


def test_static_files_and_page_are_served_with_security_headers(live):
    status, body = raw_get(live.port, "/")
    assert status == 200 and b"viewer.js" in body
    assert b"content-security-policy: default-src 'self'" in body.lower()
    assert b"x-content-type-options: nosniff" in body.lower()
    for f in ("viewer.js", "style.css", "index.html"):
        assert raw_get(live.port, f"/static/{f}")[0] == 200
    assert raw_get(live.port, "/", host="evil.example")[0] == 400, "foreign Host header refused"


def test_server_binds_to_loopback_by_default(monkeypatch):
    import inspect

    import uvicorn

    assert inspect.signature(server.serve).parameters["host"].default == "127.0.0.1"
    seen = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: seen.update(kw))
    server.serve("pool_mouse")
    assert seen["host"] == "127.0.0.1" and seen["port"] == 8765

    import argparse

    ap = argparse.ArgumentParser()
    server.register(ap.add_subparsers(dest="command"))
    args = ap.parse_args(["view"])
    assert (args.host, args.port, args.scene, args.model) == ("127.0.0.1", 8765, "pool_mouse", "default")


def test_unknown_scene_or_model_path_fails_at_startup(tmp_path):
    with pytest.raises(ValueError):
        server.create_app("no_such_scene")
    with pytest.raises(FileNotFoundError):
        server.create_app("pool_mouse", model=tmp_path / "missing.safetensors")


def test_viewer_runs_every_scene_with_the_solver_it_is_given():
    from isotrack.viewer import server

    app = server.create_app("dam_break", solver="pbf")
    assert app is not None
    cat = server.Catalog("dam_break", None, None, 0.05, "pbf")
    sim = isotrack.Simulation.from_scene(cat.scenes["dam_break"], spacing=cat.spacing, solver=cat.solver)
    assert sim.params.solver == "pbf"
    with pytest.raises(ValueError, match="unknown solver 'sph'"):
        server.create_app("dam_break", solver="sph")


def test_isotrack_view_runs_flip_unless_told_otherwise():
    # The viewer's default is the solver that keeps it real time (server.VIEWER_SOLVER);
    # 'scene' hands each scene's own [physics] solver to the app (None).
    from isotrack.cli import build_parser
    from isotrack.viewer import measure, server

    ap = build_parser()
    for cmd in ("view", "view-measure"):
        assert ap.parse_args([cmd]).solver == "flip"
        assert server.solver_arg(ap.parse_args([cmd, "--solver", "wcsph"]).solver) == "wcsph"
        assert server.solver_arg(ap.parse_args([cmd, "--solver", "scene"]).solver) is None
    assert measure.VIEWER_SOLVER == server.VIEWER_SOLVER == "flip"
    import inspect

    assert inspect.signature(server.serve).parameters["solver"].default == "flip"


def test_isotrack_view_starts_with_the_built_in_learned_surface(caplog, tmp_path):
    # `isotrack view` draws the built-in model unless told another or 'none'. It was trained on
    # WCSPH's and PBF's frames, so it meets PBF's without a note, and FLIP's (the viewer's
    # solver) with one in the server's log, as a WCSPH-trained model meets PBF's: noted, not
    # warned about.
    import asyncio
    import logging

    from isotrack.cli import build_parser
    from isotrack.viewer import server

    ap = build_parser()
    for cmd in ("view", "view-measure"):
        assert server.model_arg(ap.parse_args([cmd]).model) == isotrack.DEFAULT_MODEL
        assert server.model_arg(ap.parse_args([cmd, "--model", "none"]).model) is None
        assert server.model_arg(ap.parse_args([cmd, "--model", "m.safetensors"]).model) == Path("m.safetensors")
    def first_frame(model, solver="pbf", trained="wcsph"):
        cat = server.Catalog("dam_break", model, None, 0.05, solver=solver)
        loop = asyncio.new_event_loop()
        caplog.clear()
        try:
            with caplog.at_level(logging.WARNING, logger="isotrack.viewer"):
                s = server.Session(cat, loop)
                s._load_scene()
                f = protocol.decode_frame(s._frame(0.0))
        finally:
            loop.close()
        noted = any(f"trained on frames of the {trained} solver" in r.getMessage() for r in caplog.records)
        return cat, f, noted

    cat, f, noted = first_frame(server.model_arg("default"))
    assert cat.start_model == "surface" and f.flags & protocol.FLAG_HAS_MODEL and f.learned_lines
    assert not noted
    _, f, noted = first_frame(save_random_model(tmp_path / "wcsph.safetensors"))
    assert f.flags & protocol.FLAG_HAS_MODEL and noted
    _, f, noted = first_frame(server.model_arg("default"), server.VIEWER_SOLVER, "pbf, wcsph")
    assert server.VIEWER_SOLVER == "flip" and f.flags & protocol.FLAG_HAS_MODEL and f.learned_lines and noted


def test_a_surface_model_streams_frames_with_its_isolines_in_metres():
    import asyncio

    from isotrack.viewer import server

    model = Path(__file__).parent / "model_corpus" / "good_surface.safetensors"
    cat = server.Catalog("dam_break", model, None, 0.05)
    loop = asyncio.new_event_loop()
    try:
        s = server.Session(cat, loop)
        s._load_scene()
        f = protocol.decode_frame(s._frame(0.0))
    finally:
        loop.close()
    assert f.flags & protocol.FLAG_HAS_MODEL and f.learned_lines
    assert math.isnan(f.rmse)  # s_i / d is not φ_i: no RMSE between them
    d = s.sim.params.d
    assert np.abs(f.values).max() <= 3.6 * d  # s_i / d shown in metres
