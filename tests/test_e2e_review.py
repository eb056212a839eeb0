"""End to end in headless Chromium (issue 19): ``handover review`` on a recorded study, and the dashboard's
study view, acting only through the pages (mouse, keyboard, pixels, text) and checking against the files
(read with mcap's reader and the store's own file formats).

The study is made by the real commands: ``handover simulate-study`` (P01, P02: all 12 rounds) and
``handover run-participant`` for P03 (3 rounds, then a fourth killed with SIGKILL midway: its file has no
footer and its attempt no outcome), with short rounds (``fast_round_toml``).

Where things are drawn is checked without any camera maths: in each screenshot the bar (magenta), the
hand (skin) and the robot (the plain look's blue propulsion modules) are found by their colours; their
pixel centroids at several moments must be explained by ONE pinhole camera applied to the positions
the MCAP file gives for those moments (fitted from the pixels alone: 7 unknowns, 3 objects x 6 moments),
and the same fit with the moments' positions swapped must be much worse.
"""

from __future__ import annotations

import base64
import io
import json
import re
import signal
import subprocess
import sys
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import SHOT, BrowserKit, free_port, needs_chromium
from mcap.reader import NonSeekingReader, make_reader
from PIL import Image

from app.sim.palette import PIXELS, hsv

pytestmark = [pytest.mark.heavy, pytest.mark.browser, pytest.mark.slow, needs_chromium]

REPO = Path(__file__).resolve().parents[1]
TOKEN = "review-dashboard-token"
PANEL_LEFT_PX = 870  # the control panel covers the page right of this (1280 px wide pages)


def _cli(*args: str, timeout: float = 600) -> str:
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", *args], capture_output=True, text=True, cwd=REPO, timeout=timeout
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory, fast_round_toml: str) -> Path:
    root = tmp_path_factory.mktemp("review")
    cfg = root / "fast.toml"
    cfg.write_text(fast_round_toml)
    sdir = root / "studies" / "review"
    _cli("simulate-study", "--participants", "2", "--jobs", "2", "--out", str(sdir), "--config", str(cfg))
    _cli("run-participant", str(sdir), "P03", "--rounds", "3", "--config", str(cfg), "--progress-every", "0")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "run-participant", str(sdir), "P03", "--pace", "0.2",
         "--progress-every", "0.2", "--config", str(cfg)],
        stdout=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    progress = re.compile(r"progress round=3 attempt=1 t=[\d.]+ flushed=([\d.]+)")
    assert proc.stdout is not None
    for line in proc.stdout:
        m = progress.search(line)
        if m and float(m.group(1)) >= 3.0:
            proc.send_signal(signal.SIGKILL)  # mid-round: the writer dies
            break
    proc.wait(60)
    assert proc.returncode == -signal.SIGKILL
    return sdir


@pytest.fixture
def review_url(study: Path, tmp_path: Path) -> Iterator[tuple[str, Path]]:
    """``handover review STUDY`` (the real command) on a free port; yields its URL and stills folder."""
    stills = tmp_path / "stills"
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "review", str(study), "--port", str(free_port()), "--stills",
         str(stills)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        url = None
        for line in proc.stdout:
            m = re.search(r"open (http://127\.0\.0\.1:\d+)", line)
            if m:
                url = m.group(1)
                break
        assert url, "review printed no URL"
        yield url, stills
    finally:
        proc.terminate()
        proc.wait(20)


# ---- the files, as mcap's reader gives them ------------------------------------------------------------
class RoundFile:
    """A round's /tf poses and scene geometry, read with mcap's reader."""

    def __init__(self, path: Path) -> None:
        import trimesh
        from scipy.spatial.transform import Rotation

        self.tf: list[tuple[float, dict[str, Any]]] = []
        self.signal: list[tuple[float, str]] = []
        self.answers: list[dict[str, Any]] = []
        scene: dict[str, Any] = {}
        with open(path, "rb") as f:
            for _s, c, m in make_reader(f).iter_messages(
                topics=["/tf", "/scene", "/scene/signal", "/answers"]
            ):
                d = json.loads(m.data)
                t = m.log_time / 1e9
                if c.topic == "/tf":
                    self.tf.append((t, {x["child_frame_id"]: x for x in d["transforms"]}))
                elif c.topic == "/scene":
                    scene = d
                elif c.topic == "/scene/signal":
                    kv = {p["key"]: p["value"] for p in d["entities"][0]["metadata"]}
                    self.signal.append((t, kv["signal"]))
                else:
                    self.answers.append(d)
        self.duration = max(t for t, _ in self.tf)
        self._rot = Rotation
        # the hand's drawn geometry in its frames (vertex centroid and count of each mesh)
        self.hand: list[tuple[str, np.ndarray, int]] = []
        for e in scene["entities"]:
            if not e["frame_id"].startswith("hand/"):
                continue
            for model in e["models"]:
                mesh = trimesh.load(
                    io.BytesIO(base64.b64decode(model["data"])), file_type="glb", force="mesh"
                )
                R, p = self._pose(model["pose"]["orientation"], model["pose"]["position"])
                self.hand.append(
                    (e["frame_id"], R @ np.asarray(mesh.vertices).mean(0) + p, len(mesh.vertices))
                )

    def _pose(self, q: dict[str, float], p: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        R = self._rot.from_quat([q["x"], q["y"], q["z"], q["w"]]).as_matrix()
        return R, np.array([p["x"], p["y"], p["z"]])

    def frame(self, t: float, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The frame's world pose shown at ``t``: the latest /tf at or before it (the first before)."""
        i = max(0, int(np.searchsorted([x for x, _ in self.tf], t + 1e-9, side="right")) - 1)
        x = self.tf[i][1][name]
        return self._pose(x["rotation"], x["translation"])

    def positions(self, t: float) -> dict[str, np.ndarray]:
        """World points the blobs' centroids stand for at ``t``: bar and robot frame origins (both
        symmetric), the hand's vertex centroid."""
        pts = [self.frame(t, f)[0] @ c + self.frame(t, f)[1] for f, c, _ in self.hand]
        weights = [n for _, _, n in self.hand]
        return {
            "bar": self.frame(t, "bar")[1],
            "robot": self.frame(t, "astrobee")[1],
            "hand": np.average(pts, axis=0, weights=weights),
        }

    def signal_at(self, t: float) -> str:
        return [s for x, s in self.signal if x <= t + 1e-9][-1]


# ---- pixels --------------------------------------------------------------------------------------------
def _masks(png: bytes) -> dict[str, np.ndarray]:
    """The scene's objects by colour, left of the control panel: the bar, the hand and the signal light
    when green by the scene's pixel classes (``app.sim.palette.PIXELS``), the robot's propulsion modules
    (the plain look's blue 0.55 0.6 0.75)."""
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))[:, :PANEL_LEFT_PX]
    h, s, v = hsv(rgb)
    return {
        "bar": PIXELS["bar"].mask(rgb),
        "hand": PIXELS["skin"].mask(rgb),
        "robot": (h > 200) & (h < 250) & (s > 0.2) & (v > 0.12),  # the walls: s < 0.14
        "green": PIXELS["signal_ready"].mask(rgb),
    }


def _centroid(mask: np.ndarray, largest: bool = True) -> tuple[float, float] | None:
    """Centroid (px) of the largest connected blob of ``mask`` (else of all its pixels: the robot's two
    propulsion modules are two blobs): None when it is small (hidden) or runs under the panel's edge."""
    from scipy import ndimage

    labels, n = ndimage.label(mask)
    if n == 0:
        return None
    if largest:
        sizes = ndimage.sum(mask, labels, index=range(1, n + 1))
        mask = labels == 1 + int(np.argmax(sizes))
    ys, xs = np.nonzero(mask)
    if len(xs) < 400 or xs.max() >= PANEL_LEFT_PX - 5:  # too small, or under the panel's edge
        return None
    return float(xs.mean()), float(ys.mean())


def _fit_camera(world: np.ndarray, pixels: np.ndarray, size: tuple[int, int]) -> float:
    """RMS pixel error (px) of the best pinhole camera (position, orientation, focal length; principal
    point at the image centre) mapping ``world`` points onto ``pixels``, from many starting guesses."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    w, h = size
    centre = world.mean(0)

    def residual(x: np.ndarray) -> np.ndarray:
        R = Rotation.from_rotvec(x[:3]).as_matrix()
        pc = (world - x[3:6]) @ R.T
        depth = np.maximum(pc[:, 2], 1e-6)
        uv = np.c_[w / 2 + x[6] * pc[:, 0] / depth, h / 2 + x[6] * pc[:, 1] / depth]
        return np.where(np.repeat(pc[:, 2] > 0.05, 2), (uv - pixels).ravel(), 1e4)

    best = np.inf
    directions = [np.array(d, float) for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)]
    for d in directions:
        for dist in (0.7, 1.5, 3.0):
            c = centre + dist * (d - 1) / np.linalg.norm(d - 1)
            z = (centre - c) / np.linalg.norm(centre - c)
            x_axis = np.cross(z, [0.0, 0.0, -1.0])
            x_axis = (
                x_axis / np.linalg.norm(x_axis) if np.linalg.norm(x_axis) > 1e-6 else np.array([1.0, 0, 0])
            )
            R0 = np.stack([x_axis, np.cross(z, x_axis), z])  # camera x right, y down, z forward
            x0 = np.r_[Rotation.from_matrix(R0).as_rotvec(), c, 800.0]
            sol = least_squares(residual, x0, max_nfev=300)
            best = min(best, float(np.sqrt(np.mean(sol.fun**2))))
    return best


def _time_shown(page: Any) -> float:
    text = page.get_by_text(re.compile(r"t = [\d.]+ s")).first.inner_text()
    m = re.search(r"t = ([\d.]+) s", text)
    assert m, text
    return float(m.group(1))


def _choose(page: Any, label: str, option: str) -> None:
    BrowserKit.field(page, label).click(force=True)
    page.get_by_role("option", name=option, exact=True).click(force=True)
    page.wait_for_timeout(500)


def _move_slider(page: Any, fraction: float) -> float:
    """Click the time slider's track at ``fraction`` of its length; the time the page then shows."""
    track = page.locator(".mantine-Slider-track").first
    before = _time_shown(page)
    for _click in range(3):  # a click the busy page missed is clicked again, as a person would
        box = track.bounding_box()
        page.mouse.click(box["x"] + box["width"] * fraction, box["y"] + box["height"] / 2)
        for _ in range(40):
            page.wait_for_timeout(250)
            if _time_shown(page) != before:
                break
        if _time_shown(page) != before:
            break
    page.wait_for_timeout(1500)  # the scene's poses follow the time; a frame to draw them
    return _time_shown(page)


def _type_time(page: Any, t: float) -> float:
    """Type a time into the slider's number field and press Enter; the time the page then shows."""
    row = page.locator("div.mantine-Flex-root", has=page.locator("label:text-is('Time (s)')"))
    field = row.locator("input:not([type=hidden])").last
    for _typing in range(3):  # typed again if the busy page lost it
        field.fill(f"{t:.2f}")
        field.press("Enter")
        for _ in range(40):
            page.wait_for_timeout(250)
            if abs(_time_shown(page) - t) < 0.02:
                break
        if abs(_time_shown(page) - t) < 0.02:
            break
    page.wait_for_timeout(1500)
    return _time_shown(page)


def _red_cursor_x(page: Any) -> float:
    """Mean x (px) of the plot cursor's red pixels in the first plot."""
    png = page.locator(".uplot canvas").first.screenshot()
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    red = (rgb[..., 0] > 180) & (rgb[..., 1] < 90) & (rgb[..., 2] < 90)
    xs = np.nonzero(red)[1]
    assert len(xs) > 10, "no cursor in the plot"
    return float(xs.mean())


def _x_scales(page: Any) -> list[tuple[bool, float, float]]:
    """(time axis?, min, max) of the x scale of every plot on the page (uPlot's own state)."""
    js = (
        "() => Object.values(window.__viserTestpoints.uplots)"
        ".map(p => [p.chart.scales.x.time, p.chart.scales.x.min, p.chart.scales.x.max])"
    )
    return [(bool(a), float(b), float(c)) for a, b, c in page.evaluate(js)]


def _round_file(study: Path, pid: str, label: str) -> Path:
    k = int(re.match(r"round (\d+)", label).group(1)) - 1  # type: ignore[union-attr]
    session = json.loads((study / pid / "session.json").read_text())
    return study / pid / session["rounds"][k]["attempts"][-1]["mcap"]


def _marks(study: Path, pid: str) -> str:
    """One mark per round from session.json (the store's own file): the final attempt's outcome."""
    marks = ""
    for r in json.loads((study / pid / "session.json").read_text())["rounds"]:
        final = r["attempts"][-1] if r["attempts"] else None
        if final is None:
            marks += "·"
        elif final["outcome"] is None:
            marks += "⟳"
        else:
            marks += "✓" if final["outcome"]["success"] else "✗"
    return marks


def test_review_plays_a_round_and_draws_it_where_the_mcap_says(
    study: Path, review_url: tuple[str, Path], chromium: Any
) -> None:
    url, stills = review_url
    page = chromium.new_page(viewport=SHOT)
    page.goto(url)
    page.get_by_text("FSM state").wait_for(timeout=90_000)
    BrowserKit.field(page, "Round").click(force=True)
    labels = page.get_by_role("option").all_inner_texts()
    assert len(labels) == 12 and all(" answered" in x for x in labels)
    label = next(x for x in labels if ": r2h " in x)  # the robot brings the bar to the hand
    page.get_by_role("option", name=label, exact=True).click(force=True)
    path = _round_file(study, "P01", label)
    page.get_by_text(path.name).first.wait_for(timeout=30_000)
    _choose(page, "View", "participant's eye")
    for button in page.locator(".mantine-Notification-closeButton").all():
        button.click(force=True)
    rf = RoundFile(path)

    # Play: the time runs and the button says Pause; Pause: it stops
    page.get_by_role("button", name="Play").click()
    page.get_by_role("button", name="Pause").wait_for(timeout=10_000)
    page.wait_for_timeout(2500)
    t_running = _time_shown(page)
    page.get_by_role("button", name="Pause").click()
    page.get_by_role("button", name="Play").wait_for(timeout=10_000)
    t_paused = _time_shown(page)
    page.wait_for_timeout(1500)
    assert 0.5 < t_running <= t_paused == _time_shown(page)

    # the slider, moved with the mouse: at each time shown, the objects are where the file says
    world, pixels, cursor = [], [], []
    for fraction in (0.05, 0.3, 0.55, 0.7, 0.82, 0.95):
        t = _move_slider(page, fraction)
        assert abs(t - fraction * rf.duration) < 0.05 * rf.duration
        masks = _masks(page.screenshot())
        where = rf.positions(t)
        for name in ("bar", "hand", "robot"):
            c = _centroid(masks[name], largest=name != "robot")
            if c is not None:
                world.append(where[name])
                pixels.append(c)
        state = page.locator("p", has_text="Signal light:").first.inner_text()
        assert rf.signal_at(t) in ("off", "ready", "failure") and ("green" in state) == (
            rf.signal_at(t) == "ready"
        )
        cursor.append((t, _red_cursor_x(page)))
    assert len(world) >= 12, f"only {len(world)} objects found in the screenshots"
    W, P = np.asarray(world), np.asarray(pixels)
    rms = _fit_camera(W, P, (SHOT["width"], SHOT["height"]))
    shuffled = min(_fit_camera(np.roll(W, s, axis=0), P, (SHOT["width"], SHOT["height"])) for s in (3, 6))
    assert rms < 20.0, f"no single camera explains the drawing: {rms:.1f} px RMS"
    assert shuffled > 3 * rms, f"the check cannot tell moments apart: {shuffled:.1f} vs {rms:.1f} px"
    # the plot's cursor moves right with the time
    xs = [x for _, x in sorted(cursor)]
    assert all(b > a for a, b in zip(xs, xs[1:], strict=False)), cursor

    # the light: green exactly while the file says "ready"
    ready = [(t0, t1) for (t0, s), (t1, _) in zip(rf.signal, rf.signal[1:], strict=False) if s == "ready"]
    assert ready, "the robot never signalled in this round"
    t_green = _type_time(page, (ready[0][0] + ready[0][1]) / 2)
    assert rf.signal_at(t_green) == "ready"
    assert _masks(page.screenshot())["green"].sum() > 30 and "green (ready)" in page.inner_text("body")
    t_off = _type_time(page, ready[0][0] - 1.0)
    assert rf.signal_at(t_off) == "off" and _masks(page.screenshot())["green"].sum() == 0

    # the answers: those of answers.jsonl, and also in the round file
    k = int(label.split(":")[0].split()[1]) - 1
    lines = [json.loads(x) for x in (study / "P01" / "answers.jsonl").read_text().splitlines()]
    given = next(x for x in lines if x["round"] == k)["answers"]
    body = page.inner_text("body")
    assert "also in the round file" in body and rf.answers[0]["answers"] == given
    for sid, value in given.items():
        assert re.search(rf"{sid}: [^\n]*\s+{value}\b", body), sid

    # the plots' time axis is in seconds over the round, not dates
    assert _x_scales(page) == [(False, 0.0, pytest.approx(rf.duration, abs=0.01))] * 2

    # a still: written to the stills folder, the size of the page's view, the bar in it
    t_shot = _move_slider(page, 0.9)
    page.get_by_role("button", name="Save PNG").click()
    page.get_by_text("Saved").wait_for(timeout=30_000)
    (png,) = list(stills.glob("*.png"))
    assert png.name.startswith(f"P01-round{k + 1}-t") and f"{t_shot:.2f}" in png.name
    image = Image.open(png)
    assert image.size == (SHOT["width"], SHOT["height"])
    bar = _masks(png.read_bytes())["bar"]
    assert bar.sum() > 1000
    BrowserKit.shoot(page, "review.png", back_to=SHOT, settle_ms=1500)


def test_review_plays_an_interrupted_round_and_its_salvaged_copy(
    study: Path, review_url: tuple[str, Path], chromium: Any
) -> None:
    killed = study / "P03" / "round-3.mcap"
    last_ns = 0
    with open(killed, "rb") as f:
        try:
            for _s, _c, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                last_ns = max(last_ns, m.log_time)
        except Exception:  # noqa: BLE001 - the torn tail mcap's reader stops at
            pass
    assert last_ns > 2e9
    _cli("salvage", str(killed))  # -> round-3.salvaged.mcap beside it
    url, _ = review_url
    page = chromium.new_page(viewport=SHOT)
    page.goto(url)
    page.get_by_text("FSM state").wait_for(timeout=90_000)
    _choose(page, "Participant", "P03")
    BrowserKit.field(page, "Round").click(force=True)
    labels = page.get_by_role("option").all_inner_texts()
    interrupted = [x for x in labels if x.startswith("round 4") and "interrupted" in x]
    assert len(interrupted) == 2 and any(x.endswith("salvaged copy") for x in interrupted), labels
    page.keyboard.press("Escape")
    for label in sorted(interrupted):  # the killed file, then its salvaged copy
        _choose(page, "Round", label)
        page.get_by_text(re.compile(r"File .*round-3")).first.wait_for(timeout=30_000)
        body = page.inner_text("body")
        if label.endswith("salvaged copy"):
            assert "round-3.salvaged.mcap" in body and "complete" in body
        else:
            assert "incomplete" in body and f"plays up to {last_ns / 1e9:.2f} s" in body
        page.locator(".mantine-Slider-thumb").first.focus()
        page.keyboard.press("End")
        page.wait_for_timeout(1500)
        assert _time_shown(page) == pytest.approx(last_ns / 1e9, abs=0.006)
        assert "Not answered yet" in page.inner_text("body")


def test_dashboard_study_view_lists_three_participants_and_exports(
    study: Path, chromium: Any, tmp_path: Path
) -> None:
    from app.session.simulate import study_config_for
    from app.web import serve

    app = serve(
        study_config_for(study),
        data_root=study.parent,
        port=0,
        experimenter_port=0,
        token=TOKEN,
        track_dir=None,
        scene_rate_hz=20.0,
        exports_dir=tmp_path / "exports",
        stills_dir=tmp_path / "stills",
        block=False,
        verbose=False,
    )
    try:
        page = chromium.new_page(viewport=SHOT, accept_downloads=True)
        BrowserKit.log_in(page, app.experimenter_url, TOKEN)
        page.wait_for_timeout(1000)
        scales = _x_scales(page)
        assert len(scales) >= 2 and not any(time for time, _, _ in scales)  # seconds, not "1/1/70"
        page.get_by_role("tab", name="Study").click()
        page.get_by_text("outcomes by round").wait_for(timeout=30_000)
        page.wait_for_timeout(1000)
        rows = {
            r.split("\t")[0].strip(): r
            for r in page.locator("table", has_text="outcomes by round").locator("tr").all_inner_texts()
            if r.startswith("P0")
        }
        assert sorted(rows) == ["P01", "P02", "P03"]
        for pid in ("P01", "P02"):
            assert "finished, 12 answered" in rows[pid] and _marks(study, pid) in rows[pid]
        assert "round 4 of 12, 3 answered" in rows["P03"] and "1 interrupted" in rows["P03"]
        assert _marks(study, "P03").endswith("⟳" + "·" * 8) and _marks(study, "P03") in rows["P03"]
        # P03's rounds in detail: the answers are those of answers.jsonl
        _choose(page, "Details of", "P03")
        page.get_by_text("P03: round 4 of 12").wait_for(timeout=10_000)
        lines = [json.loads(x) for x in (study / "P03" / "answers.jsonl").read_text().splitlines()]
        # the rounds table (its header has "behaviour"; the overview's may say "failed transfers" too)
        detail = page.locator("table", has_text="behaviour").locator("tr").all_inner_texts()
        for line in lines:
            cells = detail[line["round"] + 1].split("\t")
            assert [int(c) for c in cells[-3:]] == [line["answers"][s] for s in ("S1", "S2", "S3")]
        assert "interrupted" in detail[4]
        # Export: a download link; the zip holds the long CSV (as `handover export` writes it) and the report
        page.get_by_role("button", name="Export the study (CSV + analysis)").click()
        page.get_by_text("Download:").wait_for(timeout=180_000)
        with page.expect_download() as download:
            page.locator("a[download]").first.click()
        saved = tmp_path / "export.zip"
        download.value.save_as(saved)
        cli_csv = tmp_path / "cli.csv"
        _cli("export", str(study), "--csv", str(cli_csv))
        with zipfile.ZipFile(saved) as z:
            names = z.namelist()
            csv_name = next(n for n in names if n.endswith("-long.csv"))
            assert z.read(csv_name) == cli_csv.read_bytes()
            assert any(n.endswith("report/report.md") for n in names)
    finally:
        app.stop()
