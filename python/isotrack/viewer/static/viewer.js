// isotrack viewer: draws the binary frames of isotrack/viewer/protocol.py on a canvas and
// sends small JSON commands back. No build step, no dependencies.
"use strict";

(function () {
  const HEADER_SIZE = 80;
  const VERSION = 1;
  const FLAG_HAS_MODEL = 1, FLAG_VALUE_IS_PHI_HAT = 2, FLAG_PAUSED = 4;
  const STAGE_LABELS = ["simulation", "inference", "reconstruction", "contouring",
    "ground truth", "encode"];
  const V_MIN = -0.55, V_MAX = 0.05;  // colour range of φ / d
  const N_BINS = 48;
  const SPARK_LEN = 240;

  const $ = (id) => document.getElementById(id);
  const canvas = $("view"), ctx = canvas.getContext("2d");
  const spark = $("sparkline"), sctx = spark.getContext("2d");

  // Counters for tests and the measurement script.
  const stats = window.isotrackStats = {
    connected: false, framesReceived: 0, framesDrawn: 0, bytesReceived: 0, bytesPerFrame: 0,
    fps: 0, receiveFps: 0, drawMs: 0, frame: -1, epoch: 0, seq: -1, n: 0, rmse: null,
    ms: {}, scene: null, model: null, paused: false, errors: [], showTruth: true,
    showLearned: true, dragsSent: 0, drawnFrame: -1, drawnEpoch: 0, drawnPaused: false,
  };

  let ws = null, scene = null, latest = null, dirty = false, hello = null;
  let rmseHistory = [];
  let view = { scale: 1, ox: 0, oy: 0, cssW: 0, cssH: 0, dpr: 1 };

  // --- colour map (viridis-like, 48 bins) ---
  const STOPS = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const LUT = [];
  for (let i = 0; i < N_BINS; i++) {
    const t = i / (N_BINS - 1) * (STOPS.length - 1), k = Math.min(Math.floor(t), STOPS.length - 2);
    const u = t - k, a = STOPS[k], b = STOPS[k + 1];
    LUT.push(`rgb(${Math.round(a[0] + u * (b[0] - a[0]))},${Math.round(a[1] + u * (b[1] - a[1]))},` +
      `${Math.round(a[2] + u * (b[2] - a[2]))})`);
  }

  // --- decoding ---
  function decode(buf) {
    const dv = new DataView(buf);
    const magic = String.fromCharCode(dv.getUint8(0), dv.getUint8(1), dv.getUint8(2), dv.getUint8(3));
    if (magic !== "ISOT") throw new Error("bad frame magic");
    if (dv.getUint16(4, true) !== VERSION) throw new Error("unsupported frame version");
    const f = {
      flags: dv.getUint16(6, true), epoch: dv.getUint32(8, true), frame: dv.getUint32(12, true),
      seq: dv.getUint32(16, true), time: dv.getFloat64(24, true), n: dv.getUint32(32, true),
      ms: [], bytes: buf.byteLength,
    };
    const g = dv.getUint32(36, true), gv = dv.getUint32(40, true);
    const l = dv.getUint32(44, true), lv = dv.getUint32(48, true);
    for (let i = 0; i < 6; i++) f.ms.push(dv.getFloat32(52 + 4 * i, true));
    f.rmse = dv.getFloat32(76, true);
    const n = f.n;
    let off = HEADER_SIZE;
    f.pos = new Float32Array(buf, off, 2 * n); off += 8 * n;
    f.val = new Float32Array(buf, off, n); off += 4 * n;
    f.active = new Uint8Array(buf, off, n); off += n + ((4 - n % 4) % 4);
    f.truthOff = new Uint32Array(buf, off, g + 1); off += 4 * (g + 1);
    f.truth = new Float32Array(buf, off, 2 * gv); off += 8 * gv;
    f.learnedOff = new Uint32Array(buf, off, l + 1); off += 4 * (l + 1);
    f.learned = new Float32Array(buf, off, 2 * lv); off += 8 * lv;
    if (off !== buf.byteLength) throw new Error("frame length mismatch");
    return f;
  }

  // --- geometry ---
  function layout() {
    if (!scene) return;
    const [x0, y0, x1, y1] = scene.domain;
    const dpr = window.devicePixelRatio || 1;
    const cssW = Math.max(200, canvas.parentElement.clientWidth - 2);
    const maxH = Math.max(200, window.innerHeight - 120);
    let scale = (cssW - 8) / (x1 - x0);
    if (scale * (y1 - y0) + 8 > maxH) scale = (maxH - 8) / (y1 - y0);
    const cssH = Math.ceil(scale * (y1 - y0) + 8);
    canvas.style.height = cssH + "px";
    canvas.width = Math.round(cssW * dpr);
    canvas.height = Math.round(cssH * dpr);
    view = { scale, ox: (cssW - scale * (x1 - x0)) / 2, oy: 4, cssW, cssH, dpr };
    dirty = true;
  }
  const sx = (x) => view.ox + (x - scene.domain[0]) * view.scale;
  const sy = (y) => view.oy + (scene.domain[3] - y) * view.scale;
  function toWorld(ev) {
    const r = canvas.getBoundingClientRect();
    const cx = (ev.clientX - r.left) * (view.cssW / r.width);
    const cy = (ev.clientY - r.top) * (view.cssH / r.height);
    return [scene.domain[0] + (cx - view.ox) / view.scale, scene.domain[3] - (cy - view.oy) / view.scale];
  }

  // Test hooks: world (m) → client (CSS px, for mouse events) and canvas backing-store px.
  window.isotrackWorldToClient = (x, y) => {
    const r = canvas.getBoundingClientRect();
    return [r.left + sx(x) * r.width / view.cssW, r.top + sy(y) * r.height / view.cssH];
  };
  window.isotrackWorldToCanvas = (x, y) => [sx(x) * view.dpr, sy(y) * view.dpr];

  // --- drawing ---
  function drawLines(offs, verts, color) {
    ctx.strokeStyle = color;
    ctx.lineWidth = 2;
    ctx.lineJoin = "round";
    ctx.beginPath();
    for (let k = 0; k + 1 < offs.length; k++) {
      const a = offs[k], b = offs[k + 1];
      if (b - a < 2) continue;
      ctx.moveTo(sx(verts[2 * a]), sy(verts[2 * a + 1]));
      for (let i = a + 1; i < b; i++) ctx.lineTo(sx(verts[2 * i]), sy(verts[2 * i + 1]));
    }
    ctx.stroke();
  }

  // Particles are stamped straight into an ImageData (discs of the particle radius): far
  // faster than canvas paths in software rendering (10k particles in a few ms).
  const LUT32 = new Uint32Array(N_BINS + 1);
  LUT.forEach((c, i) => {
    const [r, g, b] = c.slice(4, -1).split(",").map(Number);
    LUT32[i] = ((255 << 24) | (b << 16) | (g << 8) | r) >>> 0;  // RGBA bytes, little-endian
  });
  LUT32[N_BINS] = ((255 << 24) | 230) >>> 0;  // active particles: rgb(230, 0, 0)
  let img = null, img32 = null, stamp = null, stampKey = "";
  function discStamp(R, W) {
    const ri = Math.ceil(R), offs = [];
    for (let dy = -ri; dy <= ri; dy++)
      for (let dx = -ri; dx <= ri; dx++)
        if (dx * dx + dy * dy <= R * R + 0.25) offs.push(dy * W + dx, dx, dy);
    return { ri, offs: Int32Array.from(offs) };
  }
  function drawParticles(f) {
    const W = canvas.width, H = canvas.height, dpr = view.dpr;
    if (!img || img.width !== W || img.height !== H) {
      img = ctx.createImageData(W, H);
      img32 = new Uint32Array(img.data.buffer);
    }
    img32.fill(0xffffffff);
    const R = Math.max(0.5, scene.radius * view.scale * dpr);
    if (stampKey !== R + "/" + W) { stamp = discStamp(R, W); stampKey = R + "/" + W; }
    const { ri, offs } = stamp, m = offs.length, d = scene.d;
    const k = view.scale * dpr, x0 = scene.domain[0], y1 = scene.domain[3];
    const ox = view.ox * dpr, oy = view.oy * dpr;
    for (let i = 0; i < f.n; i++) {
      let c;
      if (f.active[i]) c = LUT32[N_BINS];
      else {
        const t = (f.val[i] / d - V_MIN) / (V_MAX - V_MIN);
        c = LUT32[Math.min(N_BINS - 1, Math.max(0, Math.floor(t * N_BINS))) | 0];
      }
      const cx = Math.round(ox + (f.pos[2 * i] - x0) * k);
      const cy = Math.round(oy + (y1 - f.pos[2 * i + 1]) * k);
      if (cx >= ri && cy >= ri && cx < W - ri && cy < H - ri) {
        const base = cy * W + cx;
        for (let j = 0; j < m; j += 3) img32[base + offs[j]] = c;
      } else {
        for (let j = 0; j < m; j += 3) {
          const px = cx + offs[j + 1], py = cy + offs[j + 2];
          if (px >= 0 && py >= 0 && px < W && py < H) img32[py * W + px] = c;
        }
      }
    }
    ctx.putImageData(img, 0, 0);
  }

  function drawWalls() {
    const [x0, y0, x1, y1] = scene.domain;
    ctx.strokeStyle = "#777";
    ctx.lineWidth = 3;
    if (!scene.open) ctx.strokeRect(sx(x0), sy(y1), (x1 - x0) * view.scale, (y1 - y0) * view.scale);
    ctx.fillStyle = "#9aa3ab";
    ctx.strokeStyle = "#5d666e";
    ctx.lineWidth = 1.5;
    for (const poly of scene.obstacles) {
      if (poly.length < 2) continue;
      ctx.beginPath();
      ctx.moveTo(sx(poly[0][0]), sy(poly[0][1]));
      for (let i = 1; i < poly.length; i++) ctx.lineTo(sx(poly[i][0]), sy(poly[i][1]));
      ctx.closePath();
      ctx.fill();
      ctx.stroke();
    }
  }

  function draw() {
    const f = latest;
    if (!f || !scene) return;
    const t0 = performance.now();
    ctx.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
    if ($("show-particles").checked) drawParticles(f);
    else {
      ctx.fillStyle = "#fff";
      ctx.fillRect(0, 0, view.cssW, view.cssH);
    }
    drawWalls();
    if ($("show-truth").checked) drawLines(f.truthOff, f.truth, "#000");
    if ($("show-learned").checked && (f.flags & FLAG_HAS_MODEL)) drawLines(f.learnedOff, f.learned, "#e00");
    const dt = performance.now() - t0;
    stats.drawMs = stats.drawMs ? 0.9 * stats.drawMs + 0.1 * dt : dt;
    stats.framesDrawn++;
    stats.drawnFrame = f.frame;
    stats.drawnEpoch = f.epoch;
    stats.drawnPaused = (f.flags & FLAG_PAUSED) !== 0;
    if (!document.body.hasAttribute("data-ready")) {
      document.body.setAttribute("data-ready", "true");
      canvas.setAttribute("data-ready", "true");
    }
  }

  // Measurement hook: draw the latest frame `n` times; mean ms per draw (pixels flushed).
  window.isotrackBenchDraw = (n) => {
    if (!latest) return null;
    const t0 = performance.now();
    for (let i = 0; i < n; i++) draw();
    ctx.getImageData(0, 0, 1, 1);
    return (performance.now() - t0) / n;
  };

  function drawSparkline() {
    const w = spark.width, h = spark.height;
    sctx.clearRect(0, 0, w, h);
    const vals = rmseHistory.filter((v) => Number.isFinite(v));
    if (vals.length < 2) return;
    const hi = Math.max(...vals) * 1.1 || 1;
    sctx.strokeStyle = "#c00";
    sctx.lineWidth = 1.5;
    sctx.beginPath();
    rmseHistory.forEach((v, i) => {
      if (!Number.isFinite(v)) return;
      const x = i / (SPARK_LEN - 1) * w, y = h - 2 - (v / hi) * (h - 4);
      if (i === 0) sctx.moveTo(x, y); else sctx.lineTo(x, y);
    });
    sctx.stroke();
    sctx.fillStyle = "#555";
    sctx.font = "10px system-ui";
    sctx.fillText(`max ${(hi / 1.1 / scene.d).toFixed(3)} d`, 4, 10);
  }

  function updateStats(f) {
    $("s-frame").textContent = String(f.frame);
    $("s-time").textContent = f.time.toFixed(2) + " s";
    $("s-n").textContent = String(f.n);
    $("s-bytes").textContent = (f.bytes / 1024).toFixed(1) + " kB";
    $("s-draw").textContent = stats.drawMs.toFixed(1) + " ms";
    const table = $("s-stages");
    if (table.rows.length !== STAGE_LABELS.length) {
      table.innerHTML = "";
      for (const s of STAGE_LABELS) {
        const row = table.insertRow(); row.insertCell().textContent = s; row.insertCell();
      }
    }
    STAGE_LABELS.forEach((s, i) => { table.rows[i].cells[1].textContent = f.ms[i].toFixed(2); });
    const hasModel = (f.flags & FLAG_HAS_MODEL) !== 0;
    // A surface model predicts s_i / d, not φ_i: no RMSE between them (NaN on the wire).
    $("s-rmse").textContent = !hasModel ? "no model"
      : Number.isFinite(f.rmse) ? `${(f.rmse * 1000).toFixed(3)} mm  (${(f.rmse / scene.d).toFixed(3)} d)`
      : "n/a (the model predicts the surface distance)";
  }

  // --- messages ---
  function showMessage(text) {
    stats.errors.push(text);
    const p = document.createElement("div");
    p.textContent = text;
    const box = $("messages");
    box.prepend(p);
    while (box.childElementCount > 20) box.lastElementChild.remove();
  }

  // Hidden, the ground truth is not computed at all (the server skips its stages).
  function sendLayers() { send({ type: "layers", truth: $("show-truth").checked }); }

  function send(obj) {
    if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(obj));
  }

  function fillSelect(sel, names, current, label) {
    sel.innerHTML = "";
    for (const n of names) {
      const o = document.createElement("option");
      o.value = n; o.textContent = label ? label(n) : n;
      sel.appendChild(o);
    }
    sel.value = current;
  }

  function applyState(s) {
    stats.scene = s.scene; stats.model = s.model; stats.paused = s.paused;
    $("scene").value = s.scene;
    $("model").value = s.model;
    $("color").value = s.model === "none" ? "phi" : s.color;  // φ̂ needs a model
    $("pause").textContent = s.paused ? "Play" : "Pause";
    $("speed").value = String(s.speed);
    $("speed-value").textContent = Number(s.speed).toFixed(2) + "×";
    const noModel = s.model === "none";
    $("show-learned").disabled = noModel;
    $("color").querySelector('option[value="phi_hat"]').disabled = noModel;
  }

  function onText(msg) {
    if (msg.type === "hello") {
      hello = msg;
      fillSelect($("scene"), msg.scenes, msg.scene);
      fillSelect($("model"), msg.models, msg.model, (n) => (n === "none" ? "(no model)" : n));
      $("model").disabled = msg.models.length < 2;
      $("speed").min = String(msg.speed_range[0]);
      $("speed").max = String(msg.speed_range[1]);
      applyState(msg);
    } else if (msg.type === "scene") {
      scene = msg;
      rmseHistory = [];
      layout();
    } else if (msg.type === "state") {
      applyState(msg);
    } else if (msg.type === "error") {
      showMessage(msg.message);
    }
  }

  function onFrame(buf) {
    let f;
    try { f = decode(buf); } catch (e) { showMessage(String(e)); return; }
    stats.framesReceived++;
    stats.bytesReceived += f.bytes;
    stats.bytesPerFrame = f.bytes;
    stats.frame = f.frame; stats.epoch = f.epoch; stats.seq = f.seq; stats.n = f.n;
    stats.rmse = Number.isFinite(f.rmse) ? f.rmse : null;
    stats.ms = Object.fromEntries(STAGE_LABELS.map((s, i) => [s, f.ms[i]]));
    stats.paused = (f.flags & FLAG_PAUSED) !== 0;
    if (scene && f.epoch !== scene.epoch) return;  // a frame of the previous scene
    if (f.flags & FLAG_HAS_MODEL) {
      rmseHistory.push(f.rmse);
      if (rmseHistory.length > SPARK_LEN) rmseHistory.shift();
    }
    latest = f;
    dirty = true;
    // Draw now unless a draw happened within the last 8 ms (then the next animation frame
    // does it): drawing costs ~1-3 ms, and frames come no faster than the simulation.
    if (document.hidden || performance.now() - lastDraw > 8) render();
  }

  function connect() {
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws";
    ws = new WebSocket(url);
    ws.binaryType = "arraybuffer";
    ws.onopen = () => {
      stats.connected = true;
      $("status").textContent = "";
      sendLayers();  // a reloaded page may come back with the box unticked
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") {
        try { onText(JSON.parse(ev.data)); } catch (e) { showMessage("bad message: " + e); }
      } else onFrame(ev.data);
    };
    ws.onclose = (ev) => {
      stats.connected = false;
      $("status").textContent = `disconnected (${ev.code})` + (ev.code === 1008 ? "" : ", retrying…");
      if (ev.code !== 1008) setTimeout(connect, 1500);
    };
  }

  // --- render loop and FPS ---
  let lastDraw = 0;
  function render() {
    if (!dirty) return;
    dirty = false;
    lastDraw = performance.now();
    draw();
    if (latest) updateStats(latest);
    drawSparkline();
  }
  function loop() { render(); requestAnimationFrame(loop); }
  let fpsDrawn = 0, fpsRecv = 0, fpsT = performance.now();
  setInterval(() => {
    const now = performance.now(), dt = (now - fpsT) / 1000;
    stats.fps = (stats.framesDrawn - fpsDrawn) / dt;
    stats.receiveFps = (stats.framesReceived - fpsRecv) / dt;
    fpsDrawn = stats.framesDrawn; fpsRecv = stats.framesReceived; fpsT = now;
    $("s-fps").textContent = stats.fps.toFixed(1);
  }, 1000);

  // --- controls ---
  $("scene").addEventListener("change", (e) => send({ type: "scene", name: e.target.value }));
  $("model").addEventListener("change", (e) => send({ type: "model", name: e.target.value }));
  $("color").addEventListener("change", (e) => send({ type: "color", by: e.target.value }));
  $("pause").addEventListener("click", () => send({ type: stats.paused ? "play" : "pause" }));
  $("step").addEventListener("click", () => send({ type: "step" }));
  $("reset").addEventListener("click", () => send({ type: "reset" }));
  $("speed").addEventListener("input", (e) => {
    $("speed-value").textContent = Number(e.target.value).toFixed(2) + "×";
    send({ type: "speed", value: Number(e.target.value) });
  });
  for (const id of ["show-truth", "show-learned", "show-particles"]) {
    $(id).addEventListener("change", () => {
      if (stats.showTruth !== $("show-truth").checked) {
        stats.showTruth = $("show-truth").checked;
        sendLayers();
      }
      stats.showLearned = $("show-learned").checked;
      dirty = true;
      render();
    });
  }
  document.addEventListener("keydown", (e) => {
    if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return;
    if (e.key === " ") { e.preventDefault(); $("pause").click(); }
    else if (e.key === "s") $("step").click();
    else if (e.key === "r") $("reset").click();
  });

  // Mouse drag: world-coordinate drag messages, at most one per 15 ms.
  let dragging = false, pending = null, lastSent = 0, timer = 0;
  function flushDrag() {
    timer = 0;
    if (!pending) return;
    send({ type: "drag", x: pending[0], y: pending[1] });
    stats.dragsSent++;
    pending = null;
    lastSent = performance.now();
  }
  function queueDrag(ev) {
    if (!scene) return;
    pending = toWorld(ev);
    const wait = 15 - (performance.now() - lastSent);
    if (wait <= 0) flushDrag();
    else if (!timer) timer = setTimeout(flushDrag, wait);
  }
  canvas.addEventListener("pointerdown", (ev) => {
    if (ev.button !== 0 || !scene) return;
    dragging = true;
    canvas.setPointerCapture(ev.pointerId);
    queueDrag(ev);
  });
  canvas.addEventListener("pointermove", (ev) => { if (dragging) queueDrag(ev); });
  function endDrag() {
    if (!dragging) return;
    dragging = false;
    if (timer) { clearTimeout(timer); }
    flushDrag();
    send({ type: "drag_end" });
  }
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  window.addEventListener("resize", () => { layout(); render(); });

  connect();
  requestAnimationFrame(loop);
})();
