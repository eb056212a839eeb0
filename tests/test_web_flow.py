"""The participant's flow through the page (protocol clients): consent, briefing, comprehension check,
the practice's criterion and its reset, the staged start of each round (the hand where the task needs
it, nothing carried over), the outcome screen, the Likert rows, the debrief; and a declined consent."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from webkit import (
    ProtocolClient,
    answer_questionnaire,
    enter_code,
    placeholder_round_factory,
    small_study,
    wait_until,
)

from app.handover.participant import HAND_REST, default_hand_start
from app.web import WebApp, serve


def _serve(tmp_path: Path, **participant: object) -> WebApp:
    return serve(
        small_study(
            "flow",
            practice_s=120.0,
            **{"onboarding": True, "demographics": True, "feedback": True, **participant},
        ),
        sessions="thread",
        port=0,
        experimenter_port=0,
        data_root=tmp_path / "studies",
        make_round=placeholder_round_factory(0.4),
        track_dir=None,
        block=False,
        verbose=False,
    )


@pytest.fixture
def app(tmp_path: Path) -> Iterator[WebApp]:
    web = _serve(tmp_path, practice_grasps=2, outcome_s=30.0)
    yield web
    web.stop()


def _press(c: ProtocolClient, label: str, timeout_s: float = 10.0) -> None:
    assert c.wait(lambda: c.find_gui(label=label, type_="GuiButtonMessage") is not None, timeout_s), (
        label,
        c.texts()[-400:],
    )
    c.click(c.find_gui(label=label, type_="GuiButtonMessage"))  # type: ignore[arg-type]


def _onboard(c: ProtocolClient, app: WebApp) -> None:
    texts = app.participants.texts
    assert c.wait(lambda: "Taking part in this study" in c.texts())
    _press(c, "I agree to take part")
    for i in range(len(texts.briefing)):
        assert c.wait(lambda i=i: f"How it works ({i + 1} of {len(texts.briefing)})" in c.modals.values())
        _press(c, "Continue" if i == len(texts.briefing) - 1 else "Next")
    for j, q in enumerate(texts.check):
        assert c.wait(lambda j=j: f"A quick check ({j + 1} of {len(texts.check)})" in c.modals.values())
        if j == 0:  # a wrong answer first: its explanation, and the same question again
            wrong = next(o for k, o in enumerate(q.options) if k != q.answer)
            _press(c, wrong)
            assert c.wait(lambda q=q: f"Not quite: {q.explain}" in c.texts())
        _press(c, q.options[q.answer])
    # the demographics form: every question optional; a wrong age is refused on the page first
    assert c.wait(lambda: "About you" in c.modals.values())
    c.set_gui(c.find_gui(label="Age (years)"), "twenty")  # type: ignore[arg-type]
    _press(c, "Continue")
    assert c.wait(lambda: "please give a whole number" in c.texts())
    c.set_gui(c.find_gui(label="Age (years)"), "27")  # type: ignore[arg-type]
    c.set_gui(c.find_gui(label="Which hand do you write with?"), "Left")  # type: ignore[arg-type]
    _press(c, "Continue")


#: How often the flow tries a grasp before it fails: on a loaded 2-core machine about one close in
#: three missed (the bar knocked away), so 3 tries failed ~1 run in 4 there.
TRIES = 6


def _grasp_once(c: ProtocolClient, s: object, n: int) -> None:
    """Hand onto the floating bar, close until the page counts grasp ``n``, open, put the bar back.

    As a participant would: the hand comes in from the side, palm first; when a close does not take
    hold (the hand can knock the weightless bar away), open, step back, put the bar back, try again.
    """
    gizmo = s.gizmo  # type: ignore[attr-defined]
    world = s.run.world  # type: ignore[attr-defined]
    target = np.array([0.02, 0.02, 0.06])  # the palm where it holds the bar at the origin

    def aside() -> None:
        c.drag_hand(gizmo.current().p_world_palm, HAND_REST)
        assert wait_until(lambda: np.linalg.norm(world.hand_pose()[0] - HAND_REST) < 0.01, 5)  # away

    def away() -> None:
        aside()
        _press(c, "Put the bar back")

    for _try in range(TRIES):
        # from the side, palm first, as the page teaches (a straight drag from anywhere can sweep the
        # fingers through the floating bar: seen knocking it ~1 m away on a loaded machine)
        if np.linalg.norm(world.hand_pose()[0] - HAND_REST) > 0.01:
            aside()
        c.drag_hand(gizmo.current().p_world_palm, target)
        assert wait_until(lambda: np.linalg.norm(world.hand_pose()[0] - target) < 0.005, 5)  # it got there
        _press(c, "Close hand")
        assert c.wait(lambda: c.find_gui(label="Open hand", type_="GuiButtonMessage") is not None, 5)
        held = c.wait(lambda: f"Grasps: **{n} of 2**" in c.texts(), 10)
        _press(c, "Open hand")
        assert c.wait(lambda: c.find_gui(label="Close hand", type_="GuiButtonMessage") is not None, 5)
        away()
        if held:
            return
    raise AssertionError(f"grasp {n} not counted in {TRIES} tries: {c.texts()[-300:]}")


def test_consent_briefing_check_practice_rounds_outcome_questionnaire_debrief(
    app: WebApp, tmp_path: Path
) -> None:
    P01 = app.manager.create_participant("P01")[1]
    storage: dict[str, str] = {}
    c = ProtocolClient(app.participant_url, storage=storage)
    try:
        assert enter_code(c, P01)
        s = app.manager.get("P01")
        assert s is not None
        _onboard(c, app)
        assert wait_until(lambda: s.snapshot.phase == "practice", 10)
        session = tmp_path / "studies" / "flow" / "P01" / "session.json"
        onboarding = json.loads(session.read_text())["onboarding"]
        assert onboarding["consent"]["agreed"] is True and onboarding["briefing"]["pages"] == 3
        assert onboarding["check"]["wrong_tries"] == 1 and "at" in onboarding["check"]
        assert onboarding["demographics"]["answered"] == ["age", "handedness"]
        demo = json.loads((session.parent / "demographics.json").read_text())["answers"]
        assert demo["age"] == 27 and demo["handedness"] == "left" and demo["gender"] is None
        # the practice's criterion: starting is refused until two grasps are done
        assert c.wait(lambda: "Grasps: **0 of 2**" in c.texts(), 10)
        _press(c, "I am ready to start")  # hidden, and refused
        assert wait_until(lambda: any("start round refused" in e.text for e in s.events), 3)
        for n in (1, 2):
            _grasp_once(c, s, n)
        assert any("the bar was put back by the participant" in e.text for e in s.events)
        _press(c, "I am ready to start")
        # round 1: staged, the hand where r2h starts it (open, to the side), whatever the practice left
        assert wait_until(lambda: s.snapshot.phase == "ready", 10)
        start = default_hand_start("r2h")
        assert wait_until(lambda: np.allclose(s.gizmo.current().p_world_palm, start.p_world_palm), 3)
        assert s.gizmo.current().grab == 0.0
        assert c.wait(lambda: "the robot **gives you** the bar" in c.texts())
        _press(c, "Start round")
        assert wait_until(lambda: s.snapshot.phase == "outcome", 10)
        assert c.wait(
            lambda: "Round over" in c.modals.values() and "You took the bar from the robot." in c.texts()
        )
        _press(c, "Continue")
        assert wait_until(lambda: s.snapshot.phase == "questionnaire", 5)
        answer_questionnaire(c, {1: 7, 2: 8, 3: 6})
        assert wait_until(lambda: s.snapshot.phase == "ready" and s.snapshot.round_index == 1, 5)
        # a reload in the staged start: onboarding and practice are not asked again, the page shows the
        # hand's true state (a closed fist set just before the reload is what the button says)
        s.gizmo.push_grasp(1.0)
        c.close()
        c2 = ProtocolClient(app.participant_url, storage=storage)
        assert c2.wait(lambda: c2.find_gui(label="Open hand", type_="GuiButtonMessage") is not None, 10)
        assert not any("Before you start" in t for t in c2.modals.values())
        _press(c2, "Start round")  # a new round: the hand is reset (open) whatever the page did before
        assert wait_until(lambda: s.snapshot.phase == "outcome", 10)
        assert s.gizmo.current().grab == 0.0
        _press(c2, "Continue")
        assert wait_until(lambda: s.snapshot.phase == "questionnaire", 5)
        answer_questionnaire(c2, {1: 2, 2: 3, 3: 4})
        assert wait_until(lambda: s.snapshot.phase == "done", 5)
        assert c2.wait(
            lambda: "Thank you" in c2.modals.values() and "You have completed every round" in c2.texts()
        )
        lines = (tmp_path / "studies" / "flow" / "P01" / "answers.jsonl").read_text().splitlines()
        assert [json.loads(x)["answers"]["S1"] for x in lines] == [7, 2]
        c2.close()
    finally:
        c.close()


def test_the_outcome_screen_goes_on_by_itself(tmp_path: Path) -> None:
    web = _serve(tmp_path, onboarding=False, demographics=False, practice_grasps=0, outcome_s=0.5)
    try:
        P02 = web.manager.create_participant("P02")[1]
        c = ProtocolClient(web.participant_url)
        assert enter_code(c, P02)
        s = web.manager.get("P02")
        assert s is not None
        _press(c, "I am ready to start")  # no criterion: the participant may start at once
        assert wait_until(lambda: s.snapshot.phase == "ready", 10)
        _press(c, "Start round")
        assert wait_until(lambda: s.snapshot.phase == "outcome", 10)
        assert wait_until(lambda: s.snapshot.phase == "questionnaire", 5)  # after 0.5 s, no click
        c.close()
    finally:
        web.stop()


def test_a_declined_consent_ends_politely_and_for_good(app: WebApp, tmp_path: Path) -> None:
    P03 = app.manager.create_participant("P03")[1]
    storage: dict[str, str] = {}
    c = ProtocolClient(app.participant_url, storage=storage)
    try:
        assert enter_code(c, P03)
        s = app.manager.get("P03")
        assert s is not None
        assert c.wait(lambda: "Taking part in this study" in c.texts())
        _press(c, "I do not agree")
        assert wait_until(lambda: s.snapshot.phase == "ended" and not s.alive, 5)
        assert c.wait(lambda: "You chose not to take part" in c.texts())
        onboarding = json.loads((tmp_path / "studies" / "flow" / "P03" / "session.json").read_text())[
            "onboarding"
        ]
        assert onboarding["consent"]["agreed"] is False
        assert not (tmp_path / "studies" / "flow" / "P03" / "round-0.mcap").exists()
    finally:
        c.close()
