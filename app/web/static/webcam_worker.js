// MediaPipe's HandLandmarker (npm @mediapipe/tasks-vision, served by the study server from
// vendor/mediapipe-tasks-vision/) in a module worker, on the CPU (wasm + XNNPACK): software WebGL
// (no GPU) took ~0.6 s a frame, the CPU ~60 ms, and in a worker the page's scene keeps its thread.
//
// Messages (webcam.js is the other side):
//   in  {init: {bundle, wasm, model, direct}}: absolute URLs of vision_bundle.mjs, its wasm folder, the
//       model; direct: null or {url, token}, the server's landmark socket (see webcam.js)
//   out {ready: true} | {error: string}
//   in  {bitmap: ImageBitmap, meta}: one camera frame (transferred; closed here) and its record's
//       fields from the page (frame, t, size, capture_ms, grab_ms, bitmap_ms)
//   out {rec, sent}: the frame's record (meta + handedness, image: [[u, v, z] x 21], world:
//       [[x, y, z] x 21] or nulls when no hand, detect_ms, worker_in_ms, worker_out_ms) and whether
//       it went to the server on the landmark socket (else the page sends it). handedness is the true
//       hand of an unmirrored image ("Right" for a right hand), unlike the legacy @mediapipe/hands'
//       selfie labels; image: u, v in [0, 1]; world: metres about the hand; detect_ms: the model's own
//       time on the frame.

// The tracker reaches nothing but the study server. tasks-vision also posts usage logs to Google
// (https://odml.pa.googleapis.com/v1/log, a minute apart): a closed lab network has no route there and
// a study must not send anything about its participants elsewhere, so any other origin is refused here
// (the logger then stops on its own: "net-send-failed").
const ownFetch = self.fetch.bind(self);
function allowed(url) {
  const u = new URL(url, self.location.href);
  return u.protocol === "data:" || u.protocol === "blob:" || u.origin === self.location.origin;
}
self.fetch = (input, init) =>
  allowed(input instanceof Request ? input.url : String(input))
    ? ownFetch(input, init)
    : Promise.reject(new TypeError("refused: only the study server is reached"));
if (typeof XMLHttpRequest === "function") {
  const ownOpen = XMLHttpRequest.prototype.open;
  XMLHttpRequest.prototype.open = function (method, url, ...rest) {
    if (!allowed(String(url))) throw new TypeError("refused: only the study server is reached");
    return ownOpen.call(this, method, url, ...rest);
  };
}

let landmarker = null;
let socket = null; // the server's landmark socket once it is open and has our token

/** Open the landmark socket (a socket that fails or closes leaves the page to send the records). */
function connect(direct) {
  let ws;
  try {
    ws = new WebSocket(direct.url);
  } catch (err) {
    return;
  }
  ws.onopen = () => {
    ws.send(JSON.stringify({ token: direct.token }));
    socket = ws;
  };
  ws.onclose = () => {
    if (socket === ws) socket = null;
  };
  ws.onerror = () => {};
}

function round5(v) {
  return Math.round(v * 1e5) / 1e5;
}

function points(list) {
  return list.map((p) => [round5(p.x), round5(p.y), round5(p.z)]);
}

async function init(urls) {
  if (urls.direct) connect(urls.direct);
  const { FilesetResolver, HandLandmarker } = await import(urls.bundle);
  const fileset = await FilesetResolver.forVisionTasks(urls.wasm, true);
  landmarker = await HandLandmarker.createFromOptions(fileset, {
    baseOptions: { modelAssetPath: urls.model, delegate: "CPU" },
    runningMode: "VIDEO",
    numHands: 1,
    minHandDetectionConfidence: 0.5,
    minHandPresenceConfidence: 0.5,
    minTrackingConfidence: 0.5,
  });
}

let lastTs = 0;

/** The hand in one frame (closed here) and the model's time on it (ms): the record's fields. */
function detect(image) {
  const t0 = performance.now();
  const ts = Math.max(t0, lastTs + 0.001); // the tracker wants increasing times
  lastTs = ts;
  let hand = null;
  try {
    const r = landmarker.detectForVideo(image, ts);
    const lm = r.landmarks && r.landmarks[0];
    const wl = r.worldLandmarks && r.worldLandmarks[0];
    const hd = r.handedness && r.handedness[0] && r.handedness[0][0];
    if (lm && wl && hd) hand = { handedness: hd.categoryName, image: points(lm), world: points(wl) };
  } finally {
    image.close();
  }
  return {
    handedness: hand ? hand.handedness : null,
    image: hand ? hand.image : null,
    world: hand ? hand.world : null,
    detect_ms: performance.now() - t0,
  };
}

self.onmessage = async (e) => {
  const m = e.data;
  if (m.init) {
    try {
      await init(m.init);
      self.postMessage({ ready: true });
    } catch (err) {
      self.postMessage({ error: String(err?.message ?? err) });
    }
  } else if (m.bitmap) {
    const worker_in_ms = performance.timeOrigin + performance.now();
    let found;
    try {
      found = detect(m.bitmap);
    } catch (err) {
      found = { handedness: null, image: null, world: null, detect_ms: 0, error: String(err?.message ?? err) };
    }
    const now = performance.timeOrigin + performance.now();
    const rec = { ...m.meta, ...found, worker_in_ms, worker_out_ms: now };
    let sent = false;
    if (socket !== null && socket.readyState === WebSocket.OPEN && socket.bufferedAmount < 1 << 18) {
      rec.via = "worker";
      rec.sent_ms = now;
      socket.send(JSON.stringify(rec));
      sent = true;
    }
    self.postMessage({ rec, sent });
  }
};
