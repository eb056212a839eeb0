"""``serve()``: the participant and experimenter viser servers in one process, and their scene workers.

Each server has exactly one scene worker thread: at ``scene_rate_hz`` it refreshes every view of that
server (scene poses, HUD, dashboard tables) inside ``server.atomic()``, each client's messages in
``client.atomic()`` and flushed at once. Session loops run in their own threads (``_session``); the
worker only reads what they published.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import secrets
import sys
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import viser

from app.handover.config import HandoverConfig
from app.session import RoundFactory, RunConfig
from app.sim.scene import SceneConfig
from app.sim.visuals import LookName, SceneVisuals
from app.web._client import PageOptions, make_server
from app.web._experimenter import ExperimenterApp
from app.web._guard import OriginPolicy
from app.web._participant import PARTICIPANT_PAGE_INPUT, ParticipantApp, eye_camera, input_choices
from app.web._scene import configure_lighting, scene_page_options
from app.web._session import Isolation, SessionManager
from app.web._webcam import MODULE as WEBCAM_MODULE
from app.web._webcam import LandmarkChannel, vendor_problem
from study.config import DEFAULT_STUDY, StudyConfig
from study.store import DEFAULT_ROOT, StudyStore
from study.texts import StudyTexts

__all__ = ["SceneWorker", "WebApp", "serve"]


class SceneWorker:
    """One thread per server: calls ``update(now)`` at ``rate_hz`` inside ``server.atomic()``, and
    also soon after each :meth:`kick` (a session process published a frame), half a period after the
    last refresh began at the soonest (and 1.5 times its duration: a slow refresh leaves the other
    threads a third of the time): frames that arrive on their own clock are pushed as they come
    instead of being sampled (two 60 Hz clocks beat: a fixed-rate worker shows ~5 of every 6 frames).
    After a kick's refresh the clock waits two periods (kicks every 10-20 ms then keep it silent).

    ``frame_s`` keeps the duration (s) of the latest frames, for the benchmark and the dashboard.
    """

    def __init__(
        self, server: viser.ViserServer, update: Callable[[float], None], rate_hz: float, name: str
    ) -> None:
        if not 1.0 <= rate_hz <= 240.0:
            raise ValueError(f"scene_rate_hz: {rate_hz} Hz is outside 1..240")
        self.server = server
        self.period_s = 1.0 / rate_hz
        self.min_gap_s = 0.5 * self.period_s
        self._update = update
        self._stop = threading.Event()
        self._kicked = threading.Event()
        self.frames = 0
        self.frame_s = np.zeros(1024)
        self.errors: list[str] = []
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._kicked.set()
        self._thread.join(2.0)

    def kick(self) -> None:
        """Something new to show: refresh as soon as the gap after the last refresh allows (any thread)."""
        self._kicked.set()

    def _wait(self, earliest: float, next_t: float) -> bool:
        """Until ``next_t`` (the clock; False) or a kick (True), but never before ``earliest``."""
        while not self._stop.is_set():
            now = time.perf_counter()
            if now >= next_t:
                return False
            if self._kicked.is_set():
                gap = earliest - now
                if gap <= 0:
                    return True
                self._stop.wait(min(gap, next_t - now))
                continue
            self._kicked.wait(next_t - now)
        return False

    def _run(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            t0 = time.perf_counter()
            self._kicked.clear()  # what arrives from here on gets the next refresh
            try:
                with self.server.atomic():
                    self._update(t0)
                self.server.flush()
            except Exception as exc:  # noqa: BLE001 - the worker must outlive any one bad frame
                if len(self.errors) < 100:
                    self.errors.append(f"{type(exc).__name__}: {exc}")
            done = time.perf_counter()
            self.frame_s[self.frames % len(self.frame_s)] = done - t0
            self.frames += 1
            next_t += self.period_s
            # a kick's refresh comes half a period after this one began at the soonest, and after a
            # slow one (the GIL is shared with the relays and viser's loop) half its time again
            earliest = t0 + max(self.min_gap_s, 1.5 * (done - t0))
            if next_t <= done:
                next_t = done  # never try to catch up on missed frames
            elif self._wait(earliest, next_t):
                # while frames keep coming the clock stays out of their way (its refresh between two
                # of them would hold the next one back by the gap)
                next_t = time.perf_counter() + self.period_s


@dataclass
class WebApp:
    """A running pair of servers (what ``serve(..., block=False)`` returns)."""

    participant_server: viser.ViserServer
    experimenter_server: viser.ViserServer
    manager: SessionManager
    participants: ParticipantApp
    experimenter: ExperimenterApp
    token: str
    participant_url: str
    experimenter_url: str
    workers: list[SceneWorker] = field(default_factory=list)
    #: the browser webcams' direct path (``serve(browser_webcam=True)``), else None
    landmarks: LandmarkChannel | None = None

    @property
    def participant_port(self) -> int:
        return self.participant_server.get_port()

    @property
    def experimenter_port(self) -> int:
        return self.experimenter_server.get_port()

    def stop(self) -> None:
        """End every session (their outcomes are stored), stop the workers and both servers."""
        for w in self.workers:
            w.stop()
        self.manager.stop_all()
        self.participant_server.stop()
        self.experimenter_server.stop()
        if self.landmarks is not None:
            self.landmarks.stop()


def _check_host(host: str) -> None:
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = host == "localhost"
    if not loopback:
        print(
            f"warning: serving on {host}: the participant and experimenter pages are reachable from other "
            "machines; the study design assumes 127.0.0.1 (use an SSH tunnel instead)",
            file=sys.stderr,
        )


def study_round_config(study: StudyConfig, source: str | None = None) -> HandoverConfig:
    """The round configuration of a study: the defaults with the study's ``[round]`` table applied;
    an invalid value is one line naming the study (``source``) and the field."""
    from app.handover.config import ConfigError
    from study.configfile import convert

    where = source or f"study {study.name!r}"
    return convert({**HandoverConfig().to_dict(), **study.round}, HandoverConfig, where, "round", ConfigError)


def serve(
    study: StudyConfig | None = None,
    host: str = "127.0.0.1",
    port: int = 8080,
    experimenter_port: int = 8081,
    *,
    data_root: str | Path = DEFAULT_ROOT,
    make_round: RoundFactory | None = None,
    practice_s: float | None = None,
    max_sessions: int = 4,
    round_config: HandoverConfig | None = None,
    scene_rate_hz: float = 60.0,
    token: str | None = None,
    track_dir: str | Path | None = "data/tracks",
    texts: StudyTexts | None = None,
    leap_url: str | None = None,
    webcam_url: str | None = None,
    browser_webcam: bool = False,
    landmark_port: int | None = 0,
    pause_when_detached: bool = True,
    idle_end_s: float | None = 600.0,
    allowed_origins: tuple[str, ...] = (),
    gil_switch_interval_s: float | None = 5e-4,
    exports_dir: str | Path = "out/exports",
    stills_dir: str | Path = "out/review-stills",
    sessions: Isolation = "process",
    look: LookName = "iss",
    shadow_map_px: int | None = None,
    block: bool = True,
    verbose: bool = True,
) -> WebApp:
    """Serve a study: participants on ``host:port``, the experimenter dashboard on ``host:experimenter_port``.

    study: the study (None: the built-in DEFAULT_STUDY). data_root: where the StudyStore keeps
    participants (``<data_root>/<study.name>/``). make_round: the round factory (default: a
    :class:`~app.handover.runner.RoundRunner`). practice_s: practice duration (s), default
    ``study.practice_s``. max_sessions: sessions running at once; more participants are refused
    politely. round_config: rates, thresholds and poses of every round (default: built-in); its
    physics and control rates drive every session. scene_rate_hz: scene updates per second per client.
    token: the experimenter's token (default a fresh
    ``secrets.token_urlsafe(16)``). track_dir: the recorded hands participants may pick (None: none);
    leap_url, webcam_url: the devices they may pick (None: not offered). browser_webcam: offer the
    participant's own webcam, tracked in their browser (``static/webcam.js``; needs ``make setup``);
    landmark_port: the port on ``host`` where the page's tracker sends its landmarks itself
    (``LandmarkChannel``; 0: a free one; a page that cannot reach it sends them over its connection;
    None: no such port, the page's connection carries them).
    texts: what participants read (default: the built-in study's folder).
    pause_when_detached: a session's run holds while no participant page shows it
    (False for benchmarks). idle_end_s: a session no page has shown this long (s) ends, freeing its
    slot (the participant resumes with the same code; None: never). allowed_origins: page origins
    besides each server's own that may open its websocket (a reverse proxy's public URL).
    gil_switch_interval_s: ``sys.setswitchinterval`` for this process (the session
    loops wake on time only when the scene worker and viser's threads yield the GIL often enough;
    None leaves it). sessions: ``"process"`` runs every participant's session in its own process (the
    front only relays inputs and streams; a crashed session process ends only that session),
    ``"thread"`` in threads of this process; with ``"process"`` the ``make_round`` factory must be
    picklable. look: what the scene looks like (``"iss"``: the US Lab and Astrobee's meshes; ``"plain"``:
    the model's own boxes, the benchmarks' baseline). shadow_map_px: the shadow map's side in texels
    instead of the scene's (``assets/scene.xml``), 0: no shadows (benchmarks). exports_dir: where the
    dashboard's study export writes (outside the study folder); stills_dir: where its review tab saves
    PNG stills. block: serve until Ctrl-C (then stop and return), else return at once.
    Ports: 0 picks free ones; viser moves to the next port when one is busy, so the URLs printed and
    returned carry the ports actually bound.
    """
    study = study or DEFAULT_STUDY
    _check_host(host)
    if browser_webcam and (problem := vendor_problem()) is not None:
        raise ValueError(problem)
    # A client that closes between the worker's connected-check and its push makes viser warn that the
    # update "will never be delivered": expected for a live stream, and nothing is lost.
    warnings.filterwarnings("ignore", message=r"Queued a \w+ on a closed connection", category=UserWarning)
    if gil_switch_interval_s is not None:
        sys.setswitchinterval(gil_switch_interval_s)
    texts = texts or StudyTexts.load()
    settings = study.participant
    cfg = RunConfig(
        round=round_config or study_round_config(study),
        practice_s=study.practice_s if practice_s is None else float(practice_s),
        onboarding=(("consent", "briefing", "check") if settings.onboarding else ())
        + (("demographics",) if settings.demographics else ()),
        practice_grasps=settings.practice_grasps,
        feedback=settings.feedback,
        outcome_s=settings.outcome_s,
    )
    visuals = SceneVisuals.of_scene(SceneConfig(physics_dt_s=cfg.round.physics_dt_s), look)
    if shadow_map_px is not None:
        visuals = visuals.with_shadow_map(int(shadow_map_px))
    eye = eye_camera(visuals)
    store = StudyStore(data_root, study)
    manager = SessionManager(
        store,
        visuals,
        cfg,
        make_round,
        max_sessions,
        pause_when_detached,
        idle_end_s,
        sessions,
        scene_rate_hz,
    )
    for line in store.take_notices():  # what the store cleaned up on start (half-made participants)
        manager.notice(line, "warning")
    token = token or secrets.token_urlsafe(16)

    # Both pages run the patched client (app/web/_client.py): the participant's camera stays at the eye
    # the server sets, without viser's menus; the dashboard keeps viser's camera and menus.
    scene_page = scene_page_options(visuals)  # the shadows' map size and filter
    modules = (WEBCAM_MODULE,) if browser_webcam else ()
    p_server = make_server(
        host,
        port,
        label="Handover study",
        page=dataclasses.replace(PARTICIPANT_PAGE_INPUT, modules=modules, **scene_page),
    )
    try:
        e_server = make_server(host, experimenter_port, label="Experimenter", page=PageOptions(**scene_page))
    except BaseException:
        p_server.stop()
        raise
    widths: tuple[tuple[viser.ViserServer, Literal["medium", "large"]], ...] = (
        (p_server, "medium"),
        (e_server, "large"),
    )
    for srv, width in widths:
        srv.gui.configure_theme(
            control_width=width,
            show_logo=False,
            show_share_button=False,
            brand_color=(34, 110, 190),
        )
        configure_lighting(srv.scene, visuals)
    p_port, e_port = p_server.get_port(), e_server.get_port()
    p_url, e_url = f"http://{host}:{p_port}", f"http://{host}:{e_port}"
    landmarks = None
    if browser_webcam and landmark_port is not None:
        try:
            landmarks = LandmarkChannel(host, landmark_port, OriginPolicy(host, p_port, allowed_origins))
        except OSError as exc:
            p_server.stop()
            e_server.stop()
            raise ValueError(f"the browser webcam's landmark port {host}:{landmark_port}: {exc}") from exc
    participants = ParticipantApp(
        p_server,
        manager,
        visuals,
        eye,
        texts,
        settings,
        input_choices(Path(track_dir) if track_dir else None, leap_url, webcam_url, browser_webcam),
        origins=OriginPolicy(host, p_port, allowed_origins),
        landmarks=landmarks,
    )
    experimenter = ExperimenterApp(
        e_server, manager, visuals, token, p_url, exports_dir=Path(exports_dir), stills_dir=Path(stills_dir)
    )
    experimenter.participants = participants
    experimenter.origins = OriginPolicy(host, e_port, allowed_origins)
    app = WebApp(
        p_server, e_server, manager, participants, experimenter, token, p_url, e_url, landmarks=landmarks
    )
    app.workers = [
        SceneWorker(p_server, participants.update, scene_rate_hz, "scene-participant"),
        SceneWorker(e_server, experimenter.update, scene_rate_hz, "scene-experimenter"),
    ]
    # session processes publish on their own clock: push each frame as it comes (SceneWorker)
    manager.on_frame = app.workers[0].kick
    for w in app.workers:
        w.start()
    if verbose:
        moved = []
        if port not in (0, p_port):
            moved.append(f"participant port {port} was busy, using {p_port}")
        if experimenter_port not in (0, e_port):
            moved.append(f"experimenter port {experimenter_port} was busy, using {e_port}")
        print(f"zerog-handover: study {study.name!r}, {study.n_rounds} rounds, data in {store.study_dir}")
        print(f"  participants:  {p_url}")
        print(f"  experimenter:  {e_url}")
        print(f"  experimenter token: {token}")
        if landmarks is not None:
            print(f"  webcam landmarks: ws://{host}:{landmarks.port} (from participants' browsers)")
        for line in moved:
            print(f"  note: {line}")
        sys.stdout.flush()
    if block:
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            app.stop()
    return app
