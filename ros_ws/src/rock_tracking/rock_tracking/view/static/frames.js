// RockAR field view: the frame pipeline (receive, decode, draw).  It runs in a dedicated worker that owns the
// view's canvas (OffscreenCanvas) and a frames-only WebSocket, so a frame never waits for the page's main thread
// (its style, layout and paint, the status and the replies), and a reply never waits behind a frame on one socket.
// Where the browser has no OffscreenCanvas (or ?frames=main), app.js runs the same pipeline on the main thread.
// Frames: binary [u32 LE header length][JSON header][JPEG]; the newest frame is decoded, older ones dropped.
"use strict";

const IN_WORKER = typeof WorkerGlobalScope !== "undefined" && self instanceof WorkerGlobalScope;

function nowWallMs() { return performance.timeOrigin + performance.now(); }

// JPEG bytes -> something drawImage takes (with close()).  WebCodecs' ImageDecoder decodes on a thread of the
// page's own process; createImageBitmap(Blob) first registers the bytes as a Blob with the browser process and
// reads them back (two more thread/process hops per frame, which a loaded tablet pays in latency).  ImageDecoder
// exists only in a secure context (http://127.0.0.1 is one; a remote http:// address is not): the fallback.
class FramePipeline {
  static MAX_DECODES = 2;

  // canvas: an HTMLCanvasElement or OffscreenCanvas; report(msg): where the per-frame records go (the main
  // thread's onPipe); wanted: "ImageDecoder" or "createImageBitmap" (the bench compares both)
  constructor(canvas, report, wanted) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.report = report;
    this.decoder = typeof ImageDecoder === "function" && wanted !== "createImageBitmap" ? "ImageDecoder" : "createImageBitmap";
    this.decoderError = null;
    this.next = null;  // the one frame waiting for a decode slot: [buffer, arrival time, arrival number]
    this.decoding = 0;  // decodes running (at most MAX_DECODES)
    this.arrived = 0;  // frames received
    this.drawnIndex = 0;  // arrival number of the frame on the canvas
    this.skipped = 0;
    this.raf = typeof requestAnimationFrame === "function" ? requestAnimationFrame.bind(self) : null;
  }

  // a binary message: ack on arrival (the server's next frame travels while this one decodes; a pipeline that
  // stalls acks nothing and the server stops after max_inflight frames).  Up to MAX_DECODES frames decode at once
  // (the decoder runs on threads of its own: a frame does not wait for the previous frame's decode, which on a
  // busy machine is mostly a wait for a core); a frame that arrives while they all run waits in the one slot and
  // a newer one replaces it (newest wins); a decoded frame older than the one drawn is dropped.
  onFrame(buf, ws) {
    const item = [buf, nowWallMs(), ++this.arrived];
    if (ws && ws.readyState === WebSocket.OPEN) ws.send('{"type":"ack"}');
    if (this.decoding < FramePipeline.MAX_DECODES) { this.decode(item); return; }
    if (this.next) this.skipped += 1;  // the waiting frame was never decoded: the newer one replaces it
    this.next = item;
  }

  async decode([buf, recv, index]) {
    this.decoding += 1;
    try {
      const n = new DataView(buf).getUint32(0, true);
      const meta = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
      const bmp = await this.decodeJpeg(new Uint8Array(buf, 4 + n));
      if (index < this.drawnIndex) {  // a newer frame's decode finished first: this one is never shown
        bmp.close();
        this.skipped += 1;
      } else {
        this.draw(bmp, meta, recv);
        this.drawnIndex = index;
      }
    } catch (e) {
      this.report({ type: "error", key: "decode", text: "A frame could not be shown (" + e + ")." });
    }
    this.decoding -= 1;
    const next = this.next;
    this.next = null;
    if (next) this.decode(next);
  }

  draw(bmp, meta, recv) {
    const w = bmp.displayWidth || bmp.width, h = bmp.displayHeight || bmp.height;
    // the canvas keeps the frame's own size and CSS letterboxes it (object-fit: contain): no scaling pass here,
    // the compositor scales
    if (this.canvas.width !== w || this.canvas.height !== h) { this.canvas.width = w; this.canvas.height = h; }
    this.ctx.drawImage(bmp, 0, 0);
    bmp.close();
    const t = nowWallMs();
    // one row per frame shown, every time on the machine's wall clock [ms]: the camera's publication, the
    // pose's, the renderer's overlay, the node's callback (rx), its send (tx), this WebSocket message (recv),
    // decoded and drawn (t) and the next animation frame after the draw (shown: the frame that presents it)
    const row = [
      meta.stamp_ns, t, meta.cam_pub_ms || null, meta.ovl_pub_ms || null, meta.seq || null, t - recv,
      meta.rx_ms || null, recv, meta.tx_ms || null, meta.pose_pub_ms || null, null, meta.cam_n || null, this.skipped,
    ];
    this.report({ type: "frame", meta, w, h, row, decoder: this.decoder, decoderError: this.decoderError });
    if (this.raf) this.raf(() => this.report({ type: "shown", stamp_ns: meta.stamp_ns, t: nowWallMs() }));
  }

  async decodeJpeg(bytes) {
    if (this.decoder === "ImageDecoder") {
      let dec = null;
      try {
        dec = new ImageDecoder({ data: bytes, type: "image/jpeg" });
        return (await dec.decode()).image;  // a VideoFrame
      } catch (e) {
        if (e.name !== "NotSupportedError" && !(e instanceof TypeError)) throw e;  // a broken frame: shown as an error
        this.decoder = "createImageBitmap";  // no JPEG support in this build: once, then the fallback for good
        this.decoderError = String(e);
      } finally {
        if (dec) dec.close();
      }
    }
    return createImageBitmap(new Blob([bytes], { type: "image/jpeg" }));
  }

  // the RGB of the displayed frame at (u, v) in [0, 1] of the image (tests and the bench read the pixels shown)
  pixel(u, v) {
    const x = Math.min(this.canvas.width - 1, Math.max(0, Math.floor(u * this.canvas.width)));
    const y = Math.min(this.canvas.height - 1, Math.max(0, Math.floor(v * this.canvas.height)));
    return [...this.ctx.getImageData(x, y, 1, 1).data].slice(0, 3);
  }
}

if (IN_WORKER) {
  let pipe = null;
  const connect = (url) => {
    const ws = new WebSocket(url);
    ws.binaryType = "arraybuffer";
    ws.onopen = () => self.postMessage({ type: "link", up: true });
    ws.onclose = () => { self.postMessage({ type: "link", up: false }); setTimeout(() => connect(url), 1000); };
    ws.onmessage = (ev) => {
      if (typeof ev.data !== "string") pipe.onFrame(ev.data, ws);
      else self.postMessage({ type: "socket_text", text: ev.data });  // an error reply: the page shows it
    };
  };
  self.onmessage = (ev) => {
    const m = ev.data;
    if (m.type === "start" && !pipe) {
      pipe = new FramePipeline(m.canvas, (x) => self.postMessage(x), m.decoder);
      connect(m.url);
    } else if (m.type === "pixel") {
      self.postMessage({ type: "pixel", id: m.id, rgb: pipe ? pipe.pixel(m.u, m.v) : null });
    }
  };
}
