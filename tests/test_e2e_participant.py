"""A first-time participant does the whole study flow in a real headless Chromium, with the default
input (the mouse and keys on the locked first-person view) and the default windows: consent, the
briefing, the comprehension check, the demographics form, the practice to its criterion, then one
round of each task in ``TASKS``, each with its outcome screen and questionnaire, and the debrief.

``TASKS`` is every task: robot-to-human, human-to-robot and collaborative (software WebGL on this
machine: ~1.3 frames/s at 1280x720; see the README's "A first-time participant").

The participant is :class:`person.Person`: it has only the page (screenshots, text, button labels),
the mouse and the keyboard, and knows only what the briefing teaches. Nothing here reads the
server's state or projects through the camera; the experimenter issues the code on the dashboard.
What happened is checked afterwards in the study's files, with their own readers (session.json,
answers.jsonl, the rounds' MCAP). Screenshots land in docs/screenshots/ (the README shows them).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import SHOTS, BrowserKit, needs_chromium
from person import Person

from app.handover.config import Task
from app.web import WebApp, serve
from study.config import ParticipantSettings, StudyConfig
from study.recorder import read_round

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.heavy, needs_chromium]

TOKEN = "e2e-participant-token"
#: what the participant answers after each round (statement -> 1..9)
RATINGS = ({1: 7, 2: 8, 3: 6}, {1: 5, 2: 6, 3: 7}, {1: 8, 2: 7, 3: 9})
#: the tasks of the study the person does (module docstring)
TASKS: tuple[Task, ...] = ("r2h", "h2r", "collab")
VIEW = {"width": 1280, "height": 720}


@pytest.fixture
def study_app(tmp_path: Path) -> Iterator[WebApp]:
    """The study as a lab would run it, every participant setting at its default (onboarding,
    demographics, outcome screens, the practice criterion), the round configuration at its defaults
    (windows included); one round per task, rigid (the behaviour does not change what a person does)."""
    study = StudyConfig(
        participant=ParticipantSettings(),
        name="firsttime",
        tasks=TASKS,
        behaviours=("rigid",),
        scheme="blocked",
        questionnaire="handover.toml",
        seed=11,
        repetitions=1,
    )
    web = serve(
        study,
        port=0,
        experimenter_port=0,
        data_root=tmp_path / "studies",
        token=TOKEN,
        track_dir=None,
        block=False,
        verbose=False,
    )
    yield web
    web.stop()


def _issue_code(chromium: Any, app: WebApp) -> str:
    """The experimenter logs in on the dashboard and creates a participant; returns the code shown."""
    ctx = chromium.new_context(viewport={"width": 960, "height": 700})
    try:
        dash = ctx.new_page()
        BrowserKit.log_in(dash, app.experimenter_url, TOKEN)
        dash.get_by_role("tab", name="Participants").click()
        dash.get_by_role("button", name="Create participant").click()
        created = dash.get_by_text("Their code (shown once")
        created.wait_for(timeout=20000)
        m = re.search(r"[0-9A-Z]{4}-[0-9A-Z]{4}-[0-9A-Z]{4}-[0-9A-Z]{2}", created.inner_text())
        assert m, created.inner_text()
        return m.group(0)
    finally:
        ctx.close()


def test_a_first_time_participant_does_practice_and_every_task(
    study_app: WebApp, chromium: Any, tmp_path: Path
) -> None:
    app = study_app
    code = _issue_code(chromium, app)
    ctx = chromium.new_context(viewport=VIEW)
    me = Person(ctx.new_page(), shots=SHOTS, prefix="e2e-")
    rounds: list[Any] = []
    outcomes: list[str] = []
    try:
        me.enter_code(app.participant_url, code)
        me.onboard()
        me.read_until(r"Grasps: \d+ of \d+", 60)
        me.wait(2000)
        me.shoot("practice.png")
        grasps = me.practise(timeout_s=420)
        for k in range(len(TASKS)):
            log = me.do_round(timeout_s=240)
            rounds.append(log)
            outcomes.append(me.outcome())
            me.answer(RATINGS[k], shot="questionnaire.png" if k == 0 else None)
        me.read_until("Thank you", 60)
        me.shoot("debrief.png")
    except BaseException:
        me.shoot("failure.png")
        print("\n".join(me.log[-60:]))
        raise
    finally:
        ctx.close()

    for r in rounds:  # what a maintainer reads with -s: how long the person took
        acted = None if r.acted_at is None or r.green_at is None else r.acted_at - r.green_at
        print(
            f"{r.task}: green -> acted {acted if acted is None else round(acted, 1)} s", *r.notes, sep="\n  "
        )
    if any(r.acted_at is None for r in rounds):
        print("the person's whole log:", *me.log, sep="\n  ")
    assert grasps >= 3
    assert sorted(r.task for r in rounds) == sorted(TASKS)
    for r in rounds:  # the person saw the green light and acted on it in every round
        assert r.green_at is not None and r.acted_at is not None, (r.task, r.notes)
    assert all(o.startswith("The robot") or "you" in o.lower() for o in outcomes), outcomes
    assert not any("ran out" in o or "floated" in o for o in outcomes), outcomes

    pdir = next(p for p in (Path(app.manager.store.study_dir)).iterdir() if (p / "session.json").exists())
    session = json.loads((pdir / "session.json").read_text())
    assert session["progress"]["next_round"] is None and session["progress"]["answered"] == len(TASKS)
    lines = [json.loads(x) for x in (pdir / "answers.jsonl").read_text().splitlines()]
    assert [x["answers"] for x in lines] == [
        {f"S{i}": v for i, v in r.items()} for r in RATINGS[: len(TASKS)]
    ]
    for entry in session["rounds"]:  # first try: one attempt per round, a success, the FSM done
        (attempt,) = entry["attempts"]
        assert attempt["outcome"]["success"] is True, (entry["task"], attempt["outcome"])
        fsm = [m["to_state"] for _, m in read_round(pdir / attempt["mcap"])["/fsm"]]
        assert fsm[-1] == "done", (entry["task"], fsm)
    for name in ("practice.png", "questionnaire.png", "outcome.png", *(f"{t}-green.png" for t in TASKS)):
        assert (SHOTS / f"e2e-{name}").stat().st_size > 20_000, name
