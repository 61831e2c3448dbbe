// RockAR field view page: a control WebSocket to the field_view node (the frame worker has its own); offline
// (no network fetch but its own server).
// Frames: see frames.js (loaded before this file: its FramePipeline runs here where there is no frame worker).
"use strict";

const $ = (id) => document.getElementById(id);
const S = {
  ws: null, id: 1, pending: new Map(), frame: null, mode: "query",
  opacity: 0.6, guideOn: true, recording: false, lastRecordState: null, noteTag: "", tags: [],
  // measurements read by the tests and the bench (window.rockarView)
  frames: 0, skipped: 0, decodedTimes: [], latencies: [], log: [], queries: [], replies: [], lastStatus: null,
  errors: new Map(),
  drawn: false,
};
window.rockarView = S;

function nowMs() { return performance.timeOrigin + performance.now(); }

function connect() {
  // with the frame worker this socket carries no frames (state, replies and the page's controls only)
  const ws = new WebSocket(wsUrl(S.framePath === "worker" ? "control" : ""));
  ws.binaryType = "arraybuffer";
  S.ws = ws;
  ws.onopen = () => { setLink(true); };
  ws.onclose = () => { setLink(false); setTimeout(connect, 1000); };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") onText(ev.data);
    else if (S.pipe) S.pipe.onFrame(ev.data, ws);
  };
}

function setLink(up) {
  $("link").textContent = up ? "connected" : "not connected to the tablet's RockAR";
  if (up) clearError("link"); else setError("link", "The view lost its connection to RockAR; retrying…");
}

function send(msg) {
  if (!S.ws || S.ws.readyState !== WebSocket.OPEN) {
    showResult("Not connected: the command was not sent.");
    return null;
  }
  msg.id = S.id++;
  S.pending.set(msg.id, { type: msg.type, t0: performance.now(), sent: nowMs() });
  S.ws.send(JSON.stringify(msg));
  return msg.id;
}

// --- frames ------------------------------------------------------------------------------------
// The frame pipeline (frames.js) runs in a worker that owns the canvas and a frames-only WebSocket where the
// browser has OffscreenCanvas (every current one); ?frames=main runs it here on the main thread instead, on the
// one socket (the bench compares both).  Either way its records come to onPipe.
const params = new URLSearchParams(location.search);
S.decoderWanted = params.get("decoder") === "createImageBitmap" ? "createImageBitmap" : "ImageDecoder";
S.framePath = params.get("frames") !== "main" && typeof Worker === "function"
  && typeof HTMLCanvasElement.prototype.transferControlToOffscreen === "function" ? "worker" : "main";
// until the first frame says which decoder the pipeline uses: the one this page would use
S.decoder = typeof ImageDecoder === "function" && S.decoderWanted !== "createImageBitmap" ? "ImageDecoder" : "createImageBitmap";
S.pixelWaits = new Map();

function wsUrl(channel) {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  return `${proto}//${location.host}/ws` + (channel ? `?channel=${channel}` : "");
}

function startFrames() {
  const c = $("view");
  if (S.framePath === "worker") {
    const off = c.transferControlToOffscreen();
    S.worker = new Worker("/static/frames.js");
    S.worker.onmessage = (ev) => onPipe(ev.data);
    S.worker.onerror = (ev) => setError("worker", "The view's frame worker failed (" + (ev.message || ev) + ").");
    S.worker.postMessage({ type: "start", canvas: off, url: wsUrl("frames"), decoder: S.decoderWanted }, [off]);
  } else {
    S.pipe = new FramePipeline(c, onPipe, S.decoderWanted);
  }
}

// the pixels shown at (u, v) in [0, 1] of the image, as a promise of [r, g, b] (the pipeline owns the canvas)
S.pixel = (u, v) => {
  if (S.pipe) return Promise.resolve(S.pipe.pixel(u, v));
  const id = S.id++;
  return new Promise((resolve) => { S.pixelWaits.set(id, resolve); S.worker.postMessage({ type: "pixel", id, u, v }); });
};

function onPipe(m) {
  switch (m.type) {
    case "frame": {
      const t = m.row[1];
      S.frame = { meta: m.meta, w: m.w, h: m.h };
      S.drawn = true;
      S.frames += 1;
      S.skipped = m.row[12];
      S.decoder = m.decoder;
      if (m.decoderError) S.decoderError = m.decoderError;
      S.decodedTimes.push(t);
      while (S.decodedTimes.length && t - S.decodedTimes[0] > 2000) S.decodedTimes.shift();
      if (m.meta.cam_pub_ms) {
        S.latencies.push(t - m.meta.cam_pub_ms);
        if (S.latencies.length > 30) S.latencies.shift();
      }
      S.log.push(m.row);
      if (S.log.length > 20000) S.log.splice(0, 10000);
      if (S.frames === 1) $("waiting").hidden = true;
      clearError("decode");
      break;
    }
    case "shown":  // the animation frame after that frame's draw
      for (let i = S.log.length - 1; i >= Math.max(0, S.log.length - 8); i--) {
        if (S.log[i][0] === m.stamp_ns && S.log[i][10] === null) { S.log[i][10] = m.t; break; }
      }
      break;
    case "pixel": {
      const resolve = S.pixelWaits.get(m.id);
      S.pixelWaits.delete(m.id);
      if (resolve) resolve(m.rgb);
      break;
    }
    case "error": setError(m.key, m.text); break;
    case "link":
      if (m.up) clearError("frames_link"); else setError("frames_link", "The view lost its frame connection; retrying…");
      break;
    case "socket_text": onText(m.text); break;
  }
}

// Where the image is on screen [CSS px], from the canvas's current layout: the status bar can reflow (a
// value got wider) after the last frame was drawn, and a tap must map through the layout it was made on.
function imageBox() {
  if (!S.drawn) return null;
  const c = $("view");
  const W = c.clientWidth, H = c.clientHeight;
  const fw = S.frame ? S.frame.w : c.width, fh = S.frame ? S.frame.h : c.height;
  const s = Math.min(W / fw, H / fh);
  const w = fw * s, h = fh * s;
  return { x: (W - w) / 2, y: (H - h) / 2, w, h };
}
Object.defineProperty(S, "box", { get: imageBox, enumerable: true });

function updateRates() {
  const n = S.decodedTimes.length;
  const fps = n > 1 ? (1000 * (n - 1)) / (S.decodedTimes[n - 1] - S.decodedTimes[0]) : 0;
  $("fps").textContent = n > 1 && nowMs() - S.decodedTimes[n - 1] < 2000 ? fps.toFixed(1) : "0";
  if (S.latencies.length) {
    const sorted = [...S.latencies].sort((a, b) => a - b);
    $("latency").textContent = sorted[Math.floor(sorted.length / 2)].toFixed(0) + " ms";
  }
  if (S.frame && nowMs() - S.decodedTimes[n - 1] > 3000) setError("frames", "No AR frames for 3 s: is the camera connected?");
  else clearError("frames");
}

// --- messages from the node ------------------------------------------------------------------
function onText(text) {
  const recv = nowMs();
  let m;
  try { m = JSON.parse(text); } catch (e) { return; }
  if (m.id !== undefined && m.id !== null && S.pending.has(m.id)) {
    const p = S.pending.get(m.id);
    S.pending.delete(m.id);
    m.roundtrip_ms = performance.now() - p.t0;
    m.sent = p.sent;
    m.recv = recv;
  }
  switch (m.type) {
    case "status": onStatus(m); break;
    case "legend": onLegend(m); break;
    case "hello": onHello(m); break;
    case "notes": $("notes-count").textContent = `${m.count} note(s) on this site`; break;
    case "reply": onReply(m); break;
    case "error":
      showResult("Refused: " + m.reason);
      if (m.what === "query" || m.what === "note_add") showAnswer(null, m.reason);
      break;
  }
}

function onHello(m) {
  S.tags = m.note_tags || [];
  const box = $("note-tags");
  box.textContent = "";
  for (const tag of S.tags) {
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = tag;
    b.setAttribute("aria-pressed", "false");
    b.onclick = () => {
      S.noteTag = S.noteTag === tag ? "" : tag;
      for (const x of box.children) x.setAttribute("aria-pressed", String(x.textContent === S.noteTag));
    };
    box.appendChild(b);
  }
}

function fmt(v, digits, unit) {
  return v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toFixed(digits) + (unit || "");
}

function onStatus(m) {
  S.lastStatus = m;
  const src = (m.source || "NONE").toUpperCase();
  const badge = $("source");
  badge.textContent = src;
  badge.className = "badge " + (src === "EDGE" ? "edge" : src === "VIO" ? "vio" : "none");
  $("inliers").textContent = fmt(m.inlier_ratio, 2);
  $("since-lock").textContent = m.since_lock_s === null || m.since_lock_s === undefined ? "never" : fmt(m.since_lock_s, 1, " s");
  $("sigma").textContent = m.sigma_m === null || m.sigma_m === undefined ? "–" : fmt(100 * m.sigma_m, 1, " cm");
  const locked = src === "EDGE";
  $("guide").hidden = locked || !S.guideOn;
  $("guide-hint").textContent = m.guide_hint || "";
  if (m.layer) markLayer(m.layer);
  if (typeof m.opacity === "number" && document.activeElement !== $("opacity")) setOpacityUi(m.opacity);
  if (typeof m.guide_enabled === "boolean") setGuideUi(m.guide_enabled);
  const rec = m.recorder;
  if (rec) {
    S.recording = !!rec.recording;
    const b = $("record");
    b.textContent = S.recording ? "Stop recording" : "Record";
    b.setAttribute("aria-pressed", String(S.recording));
    $("record-info").textContent = rec.text || "recorder: unknown";
  }
  if (m.calibration) $("calibration").textContent = "calibration: " + m.calibration;
  // plain-words problems from the graph (camera disconnected, template not found, …)
  const now = new Set();
  for (const e of m.errors || []) { now.add("g:" + e); setError("g:" + e, e); }
  for (const k of [...S.errors.keys()]) if (k.startsWith("g:") && !now.has(k)) clearError(k);
}

function onLegend(m) {
  $("legend-title").textContent = m.title || "Legend";
  const bar = $("colorbar");
  bar.textContent = "";
  for (const c of m.colors || []) {
    const s = document.createElement("span");
    s.style.background = c;
    bar.appendChild(s);
  }
  $("legend-min").textContent = m.min_label || "";
  $("legend-max").textContent = m.max_label || "";
  $("legend-units").textContent = m.units || "";
  $("legend").hidden = !(m.colors && m.colors.length);
}

function onReply(m) {
  S.replies.push({ what: m.what, ms: m.ms, roundtrip_ms: m.roundtrip_ms });
  if (S.replies.length > 200) S.replies.shift();
  switch (m.what) {
    case "query":
      showAnswer(m.result, m.result ? null : "Nothing of the site model at that point.");
      // the round trip's way [wall ms]: sent by the page, read by the node, answered, the page's message, shown
      S.queries.push({
        ms: m.roundtrip_ms, server_ms: m.ms, wait_ms: m.wait_ms, result: m.result || null,
        way: [m.sent, m.rx_ms, m.done_ms, m.recv, nowMs()],
      });
      break;
    case "note_add": showResult(`Note saved (${m.note_id}).`); $("note-text").value = ""; break;
    case "record": showResult(m.message || (m.on ? "Recording." : "Recording stopped.")); break;
    case "reinit": showResult(m.message || "Tracker re-initialising."); break;
    case "snapshot": showResult(m.message || "Snapshot saved."); break;
    case "set_layer": markLayer(m.layer); break;
    case "set_guide": setGuideUi(m.on); break;
  }
}

function showResult(text) { $("action-result").textContent = text; }

function showAnswer(r, problem) {
  const box = $("answer");
  box.textContent = "";
  if (!r) {
    box.textContent = problem || "No answer.";
  } else {
    const rows = [
      ["joint set", r.set_id || "none"],
      ["plane", r.plane_id || "none"],
      ["dip / dip dir.", `${fmt(r.dip_deg, 0, "°")} / ${fmt(r.dip_direction_deg, 0, "°")}`],
      ["distance", fmt(r.distance_m, 1, " m")],
    ];
    for (const [k, v] of Object.entries(r.susceptibility || {})) rows.push([k + " susceptibility", fmt(v, 2)]);
    const t = document.createElement("table");
    for (const [k, v] of rows) {
      const tr = t.insertRow();
      tr.insertCell().textContent = k;
      const td = tr.insertCell();
      td.textContent = v;
      td.dataset.key = k;
    }
    box.appendChild(t);
  }
  box.hidden = false;
}

const errorsShown = () => S.errors;
function setError(key, text) {
  if (S.errors.get(key) === text) return;
  S.errors.set(key, text);
  renderErrors();
}
function clearError(key) { if (S.errors.delete(key)) renderErrors(); }
function renderErrors() {
  const ul = $("errors");
  ul.textContent = "";
  for (const t of errorsShown().values()) {
    const li = document.createElement("li");
    li.textContent = t;
    ul.appendChild(li);
  }
}

// --- controls --------------------------------------------------------------------------------
function markLayer(layer) {
  for (const b of $("layers").children) {
    const on = b.dataset.layer === layer;
    b.classList.toggle("on", on);
    b.setAttribute("aria-pressed", String(on));
  }
}
function setOpacityUi(v) {
  S.opacity = v;
  $("opacity").value = String(Math.round(v * 100));
  $("opacity-value").textContent = Math.round(v * 100) + " %";
}
function setGuideUi(on) {
  S.guideOn = on;
  const b = $("guide-toggle");
  b.textContent = on ? "Guide on" : "Guide off";
  b.setAttribute("aria-pressed", String(on));
  const src = S.lastStatus ? (S.lastStatus.source || "NONE").toUpperCase() : "NONE";
  $("guide").hidden = !on || src === "EDGE";
}
function sendOpacity(v) {
  v = Math.min(1, Math.max(0, Math.round(v * 100) / 100));
  setOpacityUi(v);
  send({ type: "set_opacity", value: v });
}
function setMode(mode) {
  S.mode = mode;
  $("mode-query").setAttribute("aria-pressed", String(mode === "query"));
  $("mode-query").classList.toggle("on", mode === "query");
  $("mode-note").setAttribute("aria-pressed", String(mode === "note"));
  $("mode-note").classList.toggle("on", mode === "note");
  $("note-editor").hidden = mode !== "note";
}

function onTap(ev) {
  const box = S.box;
  if (!S.frame || !box) return;
  const r = $("view").getBoundingClientRect();
  const x = ev.clientX - r.left - box.x, y = ev.clientY - r.top - box.y;
  if (x < 0 || y < 0 || x > box.w || y > box.h) return;  // on the letterbox bars
  const u = x / box.w, v = y / box.h;
  const stamp_ns = String(S.frame.meta.stamp_ns);
  if (S.mode === "note") {
    const text = $("note-text").value.trim();
    if (!text && !S.noteTag) { showResult("Type a note or choose a tag first."); return; }
    send({ type: "note_add", u, v, stamp_ns, text, tag: S.noteTag });
  } else {
    send({ type: "query", u, v, stamp_ns });
  }
}

function init() {
  for (const b of $("layers").children) b.onclick = () => { markLayer(b.dataset.layer); send({ type: "set_layer", layer: b.dataset.layer }); };
  $("opacity").onchange = () => sendOpacity(Number($("opacity").value) / 100);
  $("opacity").oninput = () => { $("opacity-value").textContent = $("opacity").value + " %"; };
  $("opacity-down").onclick = () => sendOpacity(S.opacity - 0.1);
  $("opacity-up").onclick = () => sendOpacity(S.opacity + 0.1);
  $("guide-toggle").onclick = () => send({ type: "set_guide", on: !S.guideOn });
  $("mode-query").onclick = () => setMode("query");
  $("mode-note").onclick = () => setMode("note");
  $("record").onclick = () => send({ type: "record", on: !S.recording });
  $("reinit").onclick = () => send({ type: "reinit" });
  $("snapshot").onclick = () => send({ type: "snapshot" });
  $("view").addEventListener("pointerup", onTap);
  $("answer").onclick = () => { $("answer").hidden = true; };
  setInterval(updateRates, 500);
  startFrames();
  connect();
}

document.addEventListener("DOMContentLoaded", init);
