"""MediaPipe landmark files and streams: the real video's hand, side labels, mirroring, bad input."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.hand import (
    ICUB_JOINTS,
    ICUB_LOWER,
    ICUB_UPPER,
    HandConfig,
    LandmarkConfig,
    TrackError,
    open_source,
    track_info,
)
from app.hand.frame import HandFrame
from app.hand.landmarks import read_landmark_recording
from app.transforms import mat_from_quat

DATA = Path(__file__).resolve().parents[1] / "data" / "recordings"
VIDEO = DATA / "landmarks" / "hand-video-mediapipe.json"
J = {name: i for i, name in enumerate(ICUB_JOINTS)}


def load() -> dict[str, Any]:
    return json.loads(VIDEO.read_text())


@functools.cache
def frames_of(path: Path, config: HandConfig | None = None) -> list[HandFrame]:
    """The frames of a file (cached: the recordings are read-only, the frames are not modified)."""
    with open_source(path, config) as src:
        return list(src)


def rotation_steps_deg(frames: list[HandFrame]) -> np.ndarray:
    R = [mat_from_quat(f.q_world_palm) for f in frames]
    c = [np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0) for a, b in zip(R, R[1:], strict=False)]
    return np.degrees(np.arccos(c))


def test_video_loads_as_documented() -> None:
    info = track_info(VIDEO)
    assert info["frames"] == 400
    assert info["rate_hz"] == pytest.approx(30.0, abs=0.01)
    assert info["duration_s"] == pytest.approx(399 / 30, abs=1e-6)
    assert info["tracked_fraction"] == 1.0
    assert info["sides"] == ["right"]  # labelled "Left" by the selfie convention: a right hand
    assert info["device_sides"] == {"right": 400}


def test_palm_frame_right_handed_and_stable() -> None:
    frames = frames_of(VIDEO)
    for f in frames:
        R = mat_from_quat(f.q_world_palm)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)
    steps = rotation_steps_deg(frames)
    assert np.median(steps) < 2.0 and np.percentile(steps, 95) < 6.0 and steps.max() < 20.0


def test_palm_geometry_matches_a_right_hand() -> None:
    # The filmed palm faces the camera; the camera stands where the robot is, so the palm faces -x.
    # Fingers curl towards the palm: a curled fingertip lies on the palm side (palm frame z < 0).
    frames = frames_of(VIDEO)
    normals = np.array([-mat_from_quat(f.q_world_palm)[:, 2] for f in frames])
    assert normals.mean(axis=0)[0] < -0.7
    curled = 0
    for f in frames:
        R = mat_from_quat(f.q_world_palm)
        assert f.keypoints_world is not None
        thumb = (f.keypoints_world[2] - f.p_world_palm) @ R
        assert thumb[1] > 0.0  # right hand: the thumb (its MCP joint) is at +y of the palm frame
        if f.fingers[J["index_proximal_joint"]] + f.fingers[J["index_distal_joint"]] > 1.5:
            curled += 1
            tip = (f.keypoints_world[8] - f.keypoints_world[5]) @ R
            assert tip[2] < -0.01  # a curled index finger bends to the palm side of its knuckle
    assert curled > 20


def test_fingers_open_and_close() -> None:
    q = np.array([f.fingers for f in frames_of(VIDEO)])
    assert np.all(q >= ICUB_LOWER) and np.all(q <= ICUB_UPPER)
    for name in ("index", "medium", "pinky"):
        flex = q[:, J[f"{name}_proximal_joint"]] + q[:, J[f"{name}_distal_joint"]]
        assert flex.max() - flex.min() > 0.8, name
    thumb = q[:, J["thumb_proximal_joint"]] + q[:, J["thumb_distal_joint"]]
    assert thumb.max() - thumb.min() > 0.5


def test_ndjson_stream_equals_json_file(tmp_path: Path) -> None:
    d = load()
    path = tmp_path / "video.ndjson"
    header = {"format": "zerog-handover.landmarks", "version": 1, "fps": 30, "image_size": [1280, 720]}
    path.write_text("\n".join(json.dumps(r) for r in [header, *d["frames"]]) + "\n")
    a, b = frames_of(path), frames_of(VIDEO)
    assert len(a) == len(b) == 400
    for fa, fb in zip(a, b, strict=True):
        assert fa.t_s == pytest.approx(fb.t_s)
        np.testing.assert_allclose(fa.p_world_palm, fb.p_world_palm, atol=1e-12)
        np.testing.assert_allclose(fa.fingers, fb.fingers, atol=1e-12)


def mirrored_video(tmp_path: Path) -> Path:
    """The video as if of a left hand: geometry mirrored (x -> -x), labelled "Right" as MediaPipe would."""
    d = load()
    for r in d["frames"]:
        r["image"] = [[1.0 - u, v, z] for u, v, z in r["image"]]
        r["world"] = [[-x, y, z] for x, y, z in r["world"]]
        r["handedness"] = "Right"
    path = tmp_path / "mirrored.json"
    path.write_text(json.dumps(d))
    return path


def test_left_hand_is_mirrored_onto_the_right_sim_hand(tmp_path: Path) -> None:
    path = mirrored_video(tmp_path)
    rec = read_landmark_recording(path)
    assert all(s.hands[0].side == "left" for s in rec.samples)
    right, mirrored = frames_of(VIDEO), frames_of(path)  # mirror="auto", sim_side="right"
    for fa, fb in zip(right, mirrored, strict=True):
        assert fb.side == "right"
        np.testing.assert_allclose(fb.p_world_palm, fa.p_world_palm, atol=1e-9)
        np.testing.assert_allclose(fb.q_world_palm, fa.q_world_palm, atol=1e-9)
        np.testing.assert_allclose(fb.fingers, fa.fingers, atol=1e-9)


def test_left_hand_kept_left_is_the_mirror_image(tmp_path: Path) -> None:
    left = frames_of(mirrored_video(tmp_path), HandConfig(mirror="never", sim_side="left"))
    right = frames_of(VIDEO)
    m = np.diag([1.0, -1.0, 1.0])
    for fl, fr in zip(left[::7], right[::7], strict=True):
        assert fl.side == "left"
        np.testing.assert_allclose(fl.p_world_palm, m @ fr.p_world_palm, atol=1e-9)
        # Same palm axes convention on both hands (x fingers, z = -normal): R_left = M R_right M.
        np.testing.assert_allclose(
            mat_from_quat(fl.q_world_palm), m @ mat_from_quat(fr.q_world_palm) @ m, atol=1e-9
        )
        np.testing.assert_allclose(fl.fingers, fr.fingers, atol=1e-9)


def test_mirrored_selfie_input_is_unmirrored(tmp_path: Path) -> None:
    # A helper that mirrors frames before MediaPipe produces the mirrored geometry labelled "Right";
    # declared image_mirrored, it is the real right hand again.
    cfg = HandConfig(landmarks=LandmarkConfig(image_mirrored=True))
    rec = read_landmark_recording(mirrored_video(tmp_path), cfg.landmarks)
    assert all(s.hands[0].side == "right" for s in rec.samples)
    a, b = frames_of(VIDEO), frames_of(mirrored_video(tmp_path), cfg)
    for fa, fb in zip(a[::20], b[::20], strict=True):
        np.testing.assert_allclose(fb.p_world_palm, fa.p_world_palm, atol=1e-9)
        np.testing.assert_allclose(fb.fingers, fa.fingers, atol=1e-9)


def test_true_labels() -> None:
    rec = read_landmark_recording(VIDEO, LandmarkConfig(labels="true"))
    assert all(s.hands[0].side == "left" for s in rec.samples)


def test_a_header_says_how_its_hands_are_labelled(tmp_path: Path) -> None:
    # the browser page's tracker (tasks-vision) names the true hand: its stream says "labels": "true"
    d = load()
    for f in d["frames"]:
        f["handedness"] = {"Left": "Right", "Right": "Left"}[f["handedness"]]
    d["labels"] = "true"
    p = tmp_path / "true-labels.json"
    p.write_text(json.dumps(d))
    rec = read_landmark_recording(p, LandmarkConfig())  # the config's "selfie" is overridden
    assert all(s.hands[0].side == "right" for s in rec.samples)
    d["labels"] = "mirror"
    p.write_text(json.dumps(d))
    with pytest.raises(TrackError, match="true-labels.json: header 'labels' must be"):
        read_landmark_recording(p, LandmarkConfig())


def test_fixed_position_mode() -> None:
    cfg = HandConfig(landmarks=LandmarkConfig(position="fixed"))
    p = np.array([f.p_world_palm for f in frames_of(VIDEO, cfg)])
    assert np.ptp(p, axis=0).max() < 0.15  # only the palm's rotation about its centre moves it


def test_records_without_a_hand_and_bad_hands(tmp_path: Path) -> None:
    d = load()
    frames = d["frames"][:60]
    for r in frames[10:20]:
        r["handedness"] = r["world"] = r["image"] = None  # what our writer records without a hand
    frames[32]["world"][6] = frames[32]["world"][5]  # zero-length bone: a tracking artefact
    frames[33]["world"] = [[50.0, 50.0, 50.0]] * 21  # absurd
    path = tmp_path / "gaps.json"
    path.write_text(json.dumps({"fps": 30, "frames": frames}))
    src = open_source(path)
    out = list(src)
    assert not any(f.tracked for f in out[16:20]) and out[9].tracked and out[20].tracked
    assert all(out[i].tracked for i in range(30, 34))  # 2 frames at 30 Hz: within the hold time
    assert src.info()["dropped_hands"] == 2
    assert src.info()["dropped_first"][0].startswith("frame 32: hand 0: zero-length bone")


@pytest.mark.parametrize(
    ("corrupt", "message"),
    [
        (lambda r: r["world"].__setitem__(3, [math.nan, 0.0, 0.0]), r"'world'\[3\] is not finite"),
        (lambda r: r.update(world=r["world"][:20]), r"'world' must be 21 \[x, y, z\] landmarks, got 20"),
        (lambda r: r["image"].__setitem__(0, ["a", 0.0, 0.0]), r"'image' must be 21"),
        (lambda r: r.update(handedness=3), r"'handedness' must be"),
        (lambda r: r.update(t="0.5 s"), r"'t' must be a number"),
        (lambda r: r.update(t=math.inf), r"'t' is not finite"),
    ],
    ids=["nan", "20-points", "string-coordinate", "handedness", "t-string", "t-inf"],
)
def test_mistyped_or_nan_fields_name_file_frame_and_field(tmp_path: Path, corrupt: Any, message: str) -> None:
    d = load()
    corrupt(d["frames"][31])
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(d))
    with pytest.raises(TrackError, match=rf"broken\.json: frame 31: {message}"):
        open_source(path)


def test_bad_landmark_files(tmp_path: Path) -> None:
    p = tmp_path / "cut.json"
    p.write_text(VIDEO.read_text()[:5000])
    with pytest.raises(TrackError, match="cut.json"):
        open_source(p)
    d = load()
    d["frames"][5]["t"] = d["frames"][3]["t"]
    p2 = tmp_path / "back.json"
    p2.write_text(json.dumps(d))
    with pytest.raises(TrackError, match="frame 5.*does not increase"):
        open_source(p2)
    d = load()
    del d["frames"][7]["t"], d["frames"][7]["frame"]
    p3 = tmp_path / "not.json"
    p3.write_text(json.dumps(d))
    with pytest.raises(TrackError, match="frame 7"):
        open_source(p3)
    p4 = tmp_path / "v2.ndjson"
    p4.write_text(json.dumps({"format": "zerog-handover.landmarks", "version": 2}) + "\n" + "{}\n")
    with pytest.raises(TrackError, match="version 2"):
        open_source(p4)


# --- layouts with and without our writer's header fields; t or frame + fps; null records --------------


def assert_same(a: list[HandFrame], b: list[HandFrame]) -> None:
    assert len(a) == len(b)
    for fa, fb in zip(a, b, strict=True):
        assert fa.t_s == fb.t_s and fa.tracked == fb.tracked and fa.side == fb.side
        np.testing.assert_array_equal(fa.p_world_palm, fb.p_world_palm)
        np.testing.assert_array_equal(fa.q_world_palm, fb.q_world_palm)
        np.testing.assert_array_equal(fa.fingers, fb.fingers)


def _write(path: Path, layout: str, header: dict[str, Any], records: list[Any]) -> Path:
    if layout == "ndjson":
        lines = ([header] if header else []) + records
        path.write_text("".join(json.dumps(r) + "\n" for r in lines))
    elif layout == "list":
        path.write_text(json.dumps(records))
    else:
        path.write_text(json.dumps({**header, "frames": records}))
    return path


@pytest.mark.parametrize(
    ("layout", "header"),
    [
        ("list", {}),
        ("object", {}),
        ("object", {"fps": 30}),
        ("object", {"image_size": [1280, 720]}),
        ("object", {"landmark_order": "MediaPipe 21", "image_size": [1280, 720], "fps": 30}),
        ("ndjson", {}),
        (
            "ndjson",
            {"format": "zerog-handover.landmarks", "version": 1, "image_size": [1280, 720], "fps": 30},
        ),
    ],
    ids=["list", "object-bare", "object-fps", "object-size", "object-all", "ndjson-bare", "ndjson-header"],
)
def test_header_fields_are_optional(tmp_path: Path, layout: str, header: dict[str, Any]) -> None:
    suffix = ".ndjson" if layout == "ndjson" else ".json"
    path = _write(tmp_path / f"lm{suffix}", layout, header, load()["frames"])
    assert_same(frames_of(path), frames_of(VIDEO))  # the video is 1280x720: the default 16:9 aspect
    info = track_info(path)
    assert "MediaPipe hand landmarks" in info["format"]
    assert ("landmark_order" in info["derived"]) == ("landmark_order" not in header)
    assert ("image_size" in info["derived"]) == ("image_size" not in header)
    assert all(d["how"] for d in info["derived"].values())


def test_image_size_moves_the_palm_not_the_joints(tmp_path: Path) -> None:
    path = _write(tmp_path / "4x3.json", "object", {"image_size": [960, 720]}, load()["frames"])
    a, b = frames_of(path), frames_of(VIDEO)
    for fa, fb in zip(a, b, strict=True):
        np.testing.assert_allclose(fa.fingers, fb.fingers, rtol=0, atol=1e-12)  # rounding of the shift
    assert max(np.linalg.norm(fa.p_world_palm - fb.p_world_palm) for fa, fb in zip(a, b, strict=True)) > 0.005


@pytest.mark.parametrize("layout", ["object", "ndjson"])
def test_frame_index_and_fps_instead_of_t(tmp_path: Path, layout: str) -> None:
    records = load()["frames"]
    for r in records:
        del r["t"]
    suffix = ".ndjson" if layout == "ndjson" else ".json"
    path = _write(tmp_path / f"frames{suffix}", layout, {"fps": 30}, records)
    assert_same(frames_of(path), frames_of(VIDEO))
    assert track_info(path)["derived"]["t"]["count"] == 400
    bare = _write(tmp_path / f"nofps{suffix}", layout, {}, records)
    with pytest.raises(
        TrackError, match=r"frame 0\)?: no 't' \(seconds\) and no fps in the header to time 'frame' 0"
    ):
        open_source(bare)


@pytest.mark.parametrize("fps", [30, None])
def test_null_records_are_frames_without_a_hand(tmp_path: Path, fps: int | None) -> None:
    records: list[Any] = load()["frames"]
    for i in range(100, 130):
        records[i] = None  # a second without a hand
    for i in range(200, 210):
        records[i]["hands"] = []
        del records[i]["world"], records[i]["image"], records[i]["handedness"]
    path = _write(tmp_path / "nulls.json", "object", {} if fps is None else {"fps": fps}, records)
    out = frames_of(path)
    ref = frames_of(VIDEO)
    assert len(out) == 400
    assert [f.t_s for f in out] == pytest.approx([f.t_s for f in ref], abs=1e-12)  # times from position
    assert all(f.tracked for f in out[:100]) and not any(f.tracked for f in out[110:130])
    assert out[130].tracked and not out[209].tracked and out[210].tracked
    assert_same(out[:100], ref[:100])
    assert track_info(path)["derived"]["null record"]["count"] == 30


def test_sniff_recognises_landmark_layouts(tmp_path: Path) -> None:
    from app.hand.sources import sniff

    records = load()["frames"]
    assert sniff(_write(tmp_path / "a.json", "list", {}, records)) == "landmarks"
    assert sniff(_write(tmp_path / "b.ndjson", "ndjson", {}, records)) == "landmarks"
    assert sniff(_write(tmp_path / "c.json", "object", {"fps": 30}, records)) == "landmarks"
