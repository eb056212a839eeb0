"""Webcam -> MediaPipe Hands -> NDJSON landmark records, streamed to the handover server over local TCP.

Runs in its own virtual environment (mediapipe 0.10.21 pins numpy < 2; the application uses numpy 2),
so it imports nothing from ``app/``: only the standard library, OpenCV and MediaPipe, and those only
when it runs. Set up once (see tools/webcam/README.md):

    python3 -m venv .venv-webcam && .venv-webcam/bin/pip install --no-deps mediapipe==0.10.21 \
      && .venv-webcam/bin/pip install -r tools/webcam/requirements.txt

Then, with the server listening (``tcp://127.0.0.1:8765`` as the hand source):

    .venv-webcam/bin/python tools/webcam/webcam_landmarks.py --port 8765            # camera 0
    .venv-webcam/bin/python tools/webcam/webcam_landmarks.py --video hand.mp4 --out hand.ndjson

Output (the format ``app/hand/landmarks.py`` reads): one header line
``{"format": "zerog-handover.landmarks", "version": 1, "image_size": [w, h], "mirrored": false, ...}``,
then one record per frame ``{"frame", "t", "handedness", "score", "image": 21 x [u, v, z],
"world": 21 x [x, y, z]}`` (null fields when no hand is seen; ``"hands": [...]`` with --max-hands 2).
Frames are not mirrored unless --mirror is given (the header then says so). Only loopback hosts are
accepted: landmarks never leave this machine.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import time
from collections.abc import Iterator
from typing import Any, TextIO

FORMAT = "zerog-handover.landmarks"
LOOPBACK = ("127.0.0.1", "localhost", "::1")


def landmarks_to_lists(landmarks: Any) -> list[list[float]]:
    """MediaPipe landmark list (``.landmark`` with x, y, z) -> 21 x [x, y, z] floats."""
    return [[float(p.x), float(p.y), float(p.z)] for p in landmarks.landmark]


def hand_entries(result: Any) -> list[dict[str, Any]]:
    """The hands of one ``Hands.process`` result as plain dicts (handedness, score, image, world)."""
    image = getattr(result, "multi_hand_landmarks", None) or []
    world = getattr(result, "multi_hand_world_landmarks", None) or []
    labels = getattr(result, "multi_handedness", None) or []
    out = []
    for k, lm in enumerate(image):
        cls = labels[k].classification[0] if k < len(labels) else None
        out.append(
            {
                "handedness": None if cls is None else str(cls.label),
                "score": None if cls is None else float(cls.score),
                "image": landmarks_to_lists(lm),
                "world": landmarks_to_lists(world[k]) if k < len(world) else None,
            }
        )
    return out


def make_record(frame: int, t_s: float, hands: list[dict[str, Any]], max_hands: int) -> dict[str, Any]:
    """One NDJSON record: the single-hand layout for max_hands == 1, else a ``hands`` list."""
    if max_hands > 1:
        return {"frame": frame, "t": t_s, "hands": hands}
    h = hands[0] if hands else {"handedness": None, "score": None, "image": None, "world": None}
    return {"frame": frame, "t": t_s, **h}


def header(
    source: str, width: int, height: int, fps: float, mirrored: bool, mp_version: str
) -> dict[str, Any]:
    """The stream header line."""
    return {
        "format": FORMAT,
        "version": 1,
        "source": source,
        "image_size": [width, height],
        "fps": fps,
        "mirrored": mirrored,
        "mediapipe": mp_version,
    }


class LineSink:
    """Writes NDJSON lines to a file or to a TCP server on a loopback address (reconnecting)."""

    def __init__(self, host: str | None, port: int | None, out: TextIO | None, retry_s: float = 1.0) -> None:
        if host is not None and host not in LOOPBACK and not host.startswith("127."):
            raise SystemExit(f"--host {host!r} is not a loopback address: landmarks stay on this machine")
        self.host, self.port, self.out, self.retry_s = host, port, out, retry_s
        self.sock: socket.socket | None = None
        self.header_line: str | None = None
        self._next_try = 0.0

    def _connect(self) -> bool:
        if self.sock is not None:
            return True
        if time.monotonic() < self._next_try or self.host is None or self.port is None:
            return False
        try:
            self.sock = socket.create_connection((self.host, self.port), timeout=1.0)
            if self.header_line is not None:
                self.sock.sendall(self.header_line.encode() + b"\n")
            print(f"connected to {self.host}:{self.port}", file=sys.stderr)
            return True
        except OSError:
            self._next_try = time.monotonic() + self.retry_s
            return False

    def write(self, rec: dict[str, Any], is_header: bool = False) -> None:
        line = json.dumps(rec, separators=(",", ":"))
        if is_header:
            self.header_line = line
        if self.out is not None:
            self.out.write(line + "\n")
        if self.port is not None and self._connect():
            assert self.sock is not None
            try:
                self.sock.sendall(line.encode() + b"\n")
            except OSError:
                print("server connection lost, retrying", file=sys.stderr)
                self.sock.close()
                self.sock = None

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
        if self.out is not None:
            self.out.flush()


def frames(cap: Any, mirror: bool, from_file: bool, fps: float) -> Iterator[tuple[int, float, Any]]:
    """(index, time s, BGR image) from an OpenCV capture; file times from the frame index."""
    import cv2

    t0 = time.monotonic()
    i = 0
    while True:
        ok, img = cap.read()
        if not ok:
            return
        if mirror:
            img = cv2.flip(img, 1)
        yield i, (i / fps if from_file else time.monotonic() - t0), img
        i += 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--camera", type=int, default=0, help="OpenCV camera index (default 0)")
    src.add_argument("--video", help="read a video file instead of a camera")
    ap.add_argument("--host", default="127.0.0.1", help="landmark server host (loopback only)")
    ap.add_argument("--port", type=int, help="landmark server port (the server's tcp://127.0.0.1:PORT)")
    ap.add_argument("--out", help="also write the NDJSON stream to this file")
    ap.add_argument("--max-hands", type=int, default=1, choices=(1, 2))
    ap.add_argument("--mirror", action="store_true", help="mirror frames (selfie view) before MediaPipe")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--model-complexity", type=int, default=1, choices=(0, 1))
    ap.add_argument("--min-detection", type=float, default=0.5)
    ap.add_argument("--min-tracking", type=float, default=0.5)
    ap.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0: never)")
    ap.add_argument("--show", action="store_true", help="show the camera image with the landmarks")
    args = ap.parse_args(argv)
    if args.port is None and args.out is None:
        ap.error("give --port (stream to the server) and/or --out (write a file)")

    import cv2
    import mediapipe as mp

    cap = cv2.VideoCapture(args.video if args.video else args.camera)
    if not cap.isOpened():
        print(
            f"cannot open {'video ' + args.video if args.video else f'camera {args.camera}'}", file=sys.stderr
        )
        return 2
    if not args.video:
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, args.width)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, args.height)
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 30.0) or 30.0
    width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
    height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    out = open(args.out, "w", encoding="utf-8") if args.out else None  # noqa: SIM115 (closed below)
    sink = LineSink(args.host if args.port is not None else None, args.port, out)
    source = f"video {args.video}" if args.video else f"camera {args.camera}"
    sink.write(header(source, width, height, fps, args.mirror, mp.__version__), is_header=True)
    n = 0
    try:
        with mp.solutions.hands.Hands(
            static_image_mode=False,
            max_num_hands=args.max_hands,
            model_complexity=args.model_complexity,
            min_detection_confidence=args.min_detection,
            min_tracking_confidence=args.min_tracking,
        ) as hands:
            for i, t, img in frames(cap, args.mirror, bool(args.video), fps):
                rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
                result = hands.process(rgb)
                sink.write(make_record(i, t, hand_entries(result), args.max_hands))
                n += 1
                if args.show:
                    for lm in result.multi_hand_landmarks or []:
                        mp.solutions.drawing_utils.draw_landmarks(
                            img, lm, mp.solutions.hands.HAND_CONNECTIONS
                        )
                    cv2.imshow("webcam landmarks (q quits)", img)
                    if cv2.waitKey(1) & 0xFF == ord("q"):
                        break
                if args.max_frames and n >= args.max_frames:
                    break
    except KeyboardInterrupt:
        pass
    finally:
        cap.release()
        sink.close()
        if out is not None:
            out.close()
    print(f"{n} frames", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
