// The participant's own webcam as the hand input: MediaPipe's HandLandmarker (npm
// @mediapipe/tasks-vision and Google's hand_landmarker.task, installed by `make setup` into
// ./vendor/mediapipe-tasks-vision/ and served by the study server, never a CDN) runs in a worker of this
// page (webcam_worker.js, on the CPU); only the 21 landmarks of each frame go to the server, on the page
// channel "zerog/landmarks". The video never leaves the browser: it is drawn only into the small
// preview in the page's corner.
//
// Channels (app/web/_webcam.py is the Python side):
//   server -> page "zerog/webcam": {run: true, direct?: {port, token}, calibrate_text?: string} starts
//     the camera and the tracker (once; later messages only change the preview's caption); {run: false}
//     stops both. direct: the server's landmark socket (ws://<this page's host>:port/), where the
//     worker sends each record itself (first message {token}), so that a record does not wait for
//     this page's main thread (busy drawing the scene under software WebGL).
//   page -> server "zerog/landmarks": the same records, from here, while the worker's socket is not
//     open (none offered, or it could not connect).
//   A record, one per processed camera frame, is in the landmark record format of
//     app/hand/landmarks.py: {frame, t, handedness, image, world, size, via, capture_ms, grab_ms,
//     bitmap_ms, worker_in_ms, worker_out_ms, sent_ms, detect_ms} (t: when the frame was taken, in s
//     on the page clock; handedness: the true hand, see the worker; via: "worker" or "page", the path
//     it took; *_ms: epoch ms, for the latency bench: grab_ms when the frame was taken from the video,
//     bitmap_ms when its bitmap was ready, worker_in_ms / worker_out_ms when the worker got it and had
//     its result, sent_ms when it was sent; detect_ms: the model's own time).
//   page -> server "zerog/webcam-status": {state: "starting" | "running" | "error", error, fps}.

const VENDOR = "vendor/mediapipe-tasks-vision/";
const BONES = [
  [0, 1], [1, 2], [2, 3], [3, 4], [0, 5], [5, 6], [6, 7], [7, 8], [5, 9], [9, 10], [10, 11],
  [11, 12], [9, 13], [13, 14], [14, 15], [15, 16], [13, 17], [17, 18], [18, 19], [19, 20], [0, 17],
];

class Preview {
  constructor() {
    const box = document.createElement("div");
    box.id = "zerog-webcam";
    box.style.cssText =
      "position:fixed;left:8px;bottom:8px;z-index:1000;background:rgba(0,0,0,0.65);color:#fff;" +
      "font:12px sans-serif;padding:4px;border-radius:4px;pointer-events:none;max-width:220px";
    this.canvas = document.createElement("canvas");
    this.canvas.width = 208;
    this.canvas.height = 117;
    this.canvas.style.cssText = "display:block;width:208px;height:117px";
    this.caption = document.createElement("div");
    this.caption.id = "zerog-webcam-state";
    this.note = document.createElement("div");
    this.note.id = "zerog-webcam-note";
    this.note.style.cssText = "margin-top:2px;opacity:0.85";
    this.note.textContent = "Your camera's video stays in this browser.";
    box.append(this.canvas, this.caption, this.note);
    document.body.appendChild(box);
    this.box = box;
    this.ctx = this.canvas.getContext("2d");
  }

  draw(video, landmarks) {
    const c = this.ctx;
    const w = this.canvas.width;
    const h = this.canvas.height;
    c.save();
    // a mirror image, as people expect to see themselves; the landmarks are mirrored with it
    c.translate(w, 0);
    c.scale(-1, 1);
    c.drawImage(video, 0, 0, w, h);
    c.fillStyle = "rgba(0,0,0,0.35)";
    c.fillRect(0, 0, w, h);
    if (landmarks) {
      c.strokeStyle = "#39e07a";
      c.lineWidth = 2;
      c.beginPath();
      for (const [a, b] of BONES) {
        c.moveTo(landmarks[a][0] * w, landmarks[a][1] * h);
        c.lineTo(landmarks[b][0] * w, landmarks[b][1] * h);
      }
      c.stroke();
      c.fillStyle = "#ffffff";
      for (const p of landmarks) c.fillRect(p[0] * w - 1.5, p[1] * h - 1.5, 3, 3);
    }
    c.restore();
  }

  remove() {
    this.box.remove();
  }
}

let running = null;

async function run(api, state) {
  state.frame = 0;
  state.preview = new Preview();
  const status = (s, error = "", fps = 0) =>
    api.send("zerog/webcam-status", { state: s, error, fps });
  state.preview.caption.textContent = "Starting the camera\u2026";
  status("starting");
  try {
    state.stream = await navigator.mediaDevices.getUserMedia({
      video: { width: { ideal: 640 }, height: { ideal: 360 } },
      audio: false,
    });
    if (state.stop) return stop(state);
    const video = document.createElement("video");
    video.muted = true;
    video.playsInline = true;
    video.srcObject = state.stream;
    await video.play();
    state.video = video;
    const worker = new Worker(api.url("webcam_worker.js"), { type: "module" });
    state.worker = worker;
    const absolute = (path) => new URL(api.url(path), location.href).href;
    await new Promise((resolve, reject) => {
      worker.onerror = (e) => reject(new Error(`the hand tracker did not start: ${e.message ?? e}`));
      worker.onmessage = (e) => (e.data.ready ? resolve() : reject(new Error(e.data.error)));
      worker.postMessage({
        init: {
          bundle: absolute(VENDOR + "vision_bundle.mjs"),
          wasm: absolute(VENDOR + "wasm"),
          model: absolute(VENDOR + "hand_landmarker.task"),
          direct: state.direct
            ? {
                url: `${location.protocol === "https:" ? "wss" : "ws"}://${location.hostname}:${state.direct.port}/`,
                token: state.direct.token,
              }
            : null,
        },
      });
    });
    status("running");
    let count = 0;
    let since = performance.now();
    const onResult = (res) => {
      if (state.stop || state.preview === null) return;
      const hand = res.rec.image ? res.rec : null;
      if (!res.sent) {
        // the worker's socket is not open: this page's connection carries the record
        res.rec.via = "page";
        res.rec.sent_ms = performance.timeOrigin + performance.now();
        api.send("zerog/landmarks", res.rec);
      }
      state.preview.draw(video, hand ? hand.image : null);
      const caption = hand ? "Hand tracked" : "No hand in view";
      state.preview.caption.textContent = state.caption ? `${caption} \u00b7 ${state.caption}` : caption;
      count++;
      const now = performance.now();
      if (now - since > 2000) {
        status("running", "", (1000 * count) / (now - since));
        count = 0;
        since = now;
      }
    };
    // The frame the video shows, then the tracker on it, one at a time (a slow machine drops frames),
    // back to back (at most the camera's 30/s), not paced by the page's rendering: video-frame
    // callbacks come with the page's own frames, 1-2 a second under software WebGL (no GPU), which
    // held tracking to 2-3 frames/s (back to back: 4.7-5.6). A frame's capture time is the newest
    // callback's: exact at a GPU's 60 frames/s, older than the frame taken on a page that slow.
    // Measured and not kept: camera VideoFrames handed to the worker by a MediaStreamTrackProcessor
    // (their texture upload waits on the GPU process behind the scene: 0.4-0.65 s a frame).
    let latest = performance.timeOrigin + performance.now();
    const watch = (now, meta) => {
      latest = performance.timeOrigin + (meta.captureTime ?? meta.expectedDisplayTime ?? now);
      if (!state.stop) video.requestVideoFrameCallback(watch);
    };
    const paced = typeof video.requestVideoFrameCallback !== "function";
    if (!paced) video.requestVideoFrameCallback(watch);
    let lastGrab = 0;
    while (!state.stop) {
      if (paced) await new Promise((resolve) => requestAnimationFrame(resolve));
      const wait = 30 - (performance.now() - lastGrab); // at most the camera's rate
      if (wait > 0) await new Promise((resolve) => setTimeout(resolve, wait));
      if (state.stop) break;
      lastGrab = performance.now();
      const grab_ms = performance.timeOrigin + lastGrab;
      const capture_ms = paced ? grab_ms : latest;
      const bitmap = await createImageBitmap(video);
      const meta = {
        frame: state.frame++,
        t: (grab_ms - performance.timeOrigin) / 1000, // increasing, one per frame
        size: [video.videoWidth, video.videoHeight],
        capture_ms,
        grab_ms,
        bitmap_ms: performance.timeOrigin + performance.now(),
      };
      const res = await new Promise((resolve) => {
        worker.onmessage = (e) => resolve(e.data);
        worker.postMessage({ bitmap, meta }, [bitmap]);
      });
      onResult(res);
    }
  } catch (err) {
    console.error("zerog webcam:", err);
    if (state.preview)
      state.preview.caption.textContent = "The camera could not start: " + String(err?.message ?? err);
    status("error", String(err?.message ?? err));
  }
}

function stop(state) {
  state.stop = true;
  if (state.stream) for (const t of state.stream.getTracks()) t.stop();
  if (state.worker) state.worker.terminate();
  state.worker = null;
  if (state.preview) state.preview.remove();
  state.preview = null;
}

export function start(api) {
  api.on("zerog/webcam", (cmd) => {
    if (cmd && cmd.run) {
      if (running === null) {
        running = { stop: false, caption: cmd.calibrate_text || "", direct: cmd.direct || null };
        run(api, running);
      } else if (typeof cmd.calibrate_text === "string") {
        running.caption = cmd.calibrate_text;
      }
    } else if (running !== null) {
      stop(running);
      running = null;
    }
  });
}
