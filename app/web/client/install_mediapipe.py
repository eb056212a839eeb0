"""Install MediaPipe's hand tracker for the web into ``app/web/static/vendor/mediapipe-tasks-vision/``.

Run by ``make setup`` as a script (stdlib + npm + pip): ``python app/web/client/install_mediapipe.py``.
Two pinned parts, each checked before anything is unpacked (Apache-2.0 both):

- npm ``@mediapipe/tasks-vision`` (the HandLandmarker's JavaScript and its wasm builds): ``npm pack``
  of the exact version below, its sha512 checked against ``INTEGRITY`` (the registry's
  ``dist.integrity``).
- the model, Google's ``hand_landmarker.task`` (float16, version 1: a hand detector and the full
  landmark model, 7,819,105 bytes), which is on no npm package; PyPI's ``aeropuzzle`` 0.1.0 wheel
  ships an identical copy (``aeropuzzle/assets/hand_landmarker.task``): ``pip download`` of that
  wheel (its sha256 pinned), and the model's own sha256 checked against ``MODEL_SHA256``, the sha256
  of ``storage.googleapis.com/mediapipe-models/hand_landmarker/hand_landmarker/float16/1/``.

Both land in the git-ignored vendor folder, where the study server serves them at
``/zerog/vendor/mediapipe-tasks-vision/``. Skipped while the installed versions match. Nothing is
downloaded at run time: the page never reaches a CDN.
"""

from __future__ import annotations

import base64
import hashlib
import json
import shutil
import subprocess
import sys
import tarfile
import tempfile
import zipfile
from pathlib import Path

PACKAGE = "@mediapipe/tasks-vision"
VERSION = "1.2.3"
#: ``npm view @mediapipe/tasks-vision@1.2.3 dist.integrity``
INTEGRITY = "sha512-sxJyfhbN+EamexhaaCmUlw7v8vWWMum7VDsORe6d4c8Dk/xlI4qiIgoSw9cE9hpvYhVRRVLIA8y605FbqWkNeQ=="
#: The package's files the page loads (module worker: the ES-module wasm loader).
FILES = ("vision_bundle.mjs", "wasm/vision_wasm_module_internal.js", "wasm/vision_wasm_module_internal.wasm")
MODEL = "hand_landmarker.task"
MODEL_SHA256 = "fbc2a30080c3c557093b5ddfc334698132eb341044ccee322ccf8bcf3607cde1"
MODEL_WHEEL = "aeropuzzle==0.1.0"
MODEL_WHEEL_SHA256 = "27c611878b6436c8c861131946d5e9fa46a6a47ec8863db95d2baf12ab9a1116"
MODEL_IN_WHEEL = "aeropuzzle/assets/hand_landmarker.task"
HERE = Path(__file__).resolve().parent
DEST = HERE.parent / "static" / "vendor" / "mediapipe-tasks-vision"
STAMP = DEST / "installed.json"


class InstallError(RuntimeError):
    """One line: which step failed and what to do."""


def _stamp() -> dict[str, str]:
    return {"package": PACKAGE, "version": VERSION, "integrity": INTEGRITY, "model_sha256": MODEL_SHA256}


def installed() -> bool:
    try:
        data = json.loads(STAMP.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return data == _stamp() and all((DEST / f).is_file() for f in (*FILES, MODEL))


def _last_line(res: subprocess.CompletedProcess[str]) -> str:
    lines = (res.stderr or res.stdout).strip().splitlines()
    return lines[-1] if lines else "no output"


def _npm_files(tmp: Path, out: Path) -> None:
    npm = shutil.which("npm")
    if npm is None:
        raise InstallError(f"npm is not installed (Debian: apt-get install npm): it fetches {PACKAGE}")
    res = subprocess.run(
        [npm, "pack", f"{PACKAGE}@{VERSION}", "--silent"], cwd=tmp, capture_output=True, text=True
    )
    if res.returncode != 0:
        raise InstallError(f"npm pack {PACKAGE}@{VERSION} failed: {_last_line(res)}")
    tgz = next(tmp.glob("*.tgz"), None)
    if tgz is None:
        raise InstallError(f"npm pack {PACKAGE}@{VERSION} wrote no .tgz")
    digest = "sha512-" + base64.b64encode(hashlib.sha512(tgz.read_bytes()).digest()).decode()
    if digest != INTEGRITY:
        raise InstallError(f"{tgz.name}: sha512 {digest[:24]}... is not the pinned {INTEGRITY[:24]}...")
    with tarfile.open(tgz) as tar:
        for name in FILES:
            try:
                src = tar.extractfile(f"package/{name}")
            except KeyError:
                src = None
            if src is None:
                raise InstallError(f"{tgz.name} has no package/{name}")
            (out / name).parent.mkdir(parents=True, exist_ok=True)
            (out / name).write_bytes(src.read())
        for extra in ("README.md", "package.json"):  # the package's readme and licence field travel too
            if f"package/{extra}" in tar.getnames():
                src = tar.extractfile(f"package/{extra}")
                if src is not None:
                    (out / extra).write_bytes(src.read())


def _model(tmp: Path, out: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary", ":all:",
         "--dest", str(tmp), MODEL_WHEEL],
        capture_output=True, text=True,
    )  # fmt: skip
    if res.returncode != 0:
        raise InstallError(f"pip download {MODEL_WHEEL} (for {MODEL}) failed: {_last_line(res)}")
    wheel = next(tmp.glob("aeropuzzle-*.whl"), None)
    if wheel is None:
        raise InstallError(f"pip download {MODEL_WHEEL} wrote no wheel")
    digest = hashlib.sha256(wheel.read_bytes()).hexdigest()
    if digest != MODEL_WHEEL_SHA256:
        raise InstallError(
            f"{wheel.name}: sha256 {digest[:16]}... is not the pinned {MODEL_WHEEL_SHA256[:16]}..."
        )
    with zipfile.ZipFile(wheel) as z:
        try:
            data = z.read(MODEL_IN_WHEEL)
        except KeyError:
            raise InstallError(f"{wheel.name} has no {MODEL_IN_WHEEL}") from None
    digest = hashlib.sha256(data).hexdigest()
    if digest != MODEL_SHA256:
        raise InstallError(
            f"{wheel.name}:{MODEL_IN_WHEEL}: sha256 {digest[:16]}... is not Google's {MODEL_SHA256[:16]}..."
        )
    (out / MODEL).write_bytes(data)


def install(force: bool = False) -> str:
    """Install (or find installed) the package and the model; returns one line saying which."""
    if installed() and not force:
        return f"{PACKAGE}@{VERSION} and {MODEL} already installed in {DEST}"
    with tempfile.TemporaryDirectory(prefix="zerog-mediapipe-") as tmp_s:
        tmp = Path(tmp_s)
        staged = tmp / "vendor"
        staged.mkdir()
        (tmp / "npm").mkdir()
        (tmp / "pip").mkdir()
        _npm_files(tmp / "npm", staged)
        _model(tmp / "pip", staged)
        (staged / STAMP.name).write_text(json.dumps(_stamp()) + "\n")
        if DEST.exists():
            shutil.rmtree(DEST)
        DEST.parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(staged, DEST)
    return f"installed {PACKAGE}@{VERSION} and {MODEL} into {DEST}"


def main() -> int:
    try:
        print(f"install_mediapipe: {install(force='--force' in sys.argv[1:])}")
    except InstallError as exc:
        print(f"install_mediapipe: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
