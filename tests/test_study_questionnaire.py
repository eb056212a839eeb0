"""Questionnaire definition (questionnaires/handover.toml), loader errors and answer validation."""

from pathlib import Path

import pytest

from study.questionnaire import (
    AnswerError,
    Questionnaire,
    QuestionnaireError,
    load_questionnaire,
    validate_answers,
)

HANDOVER = load_questionnaire("handover.toml")

MINIMAL = """
id = "q"
language = "en"
[scale]
min = 1
max = 5
[scale.labels]
1 = "No"
5 = "Yes"
[[statements]]
id = "A"
text = "First."
construct = "c1"
[[statements]]
id = "B"
text = "Second."
construct = "c2"
"""


def test_handover_questionnaire_matches_the_paper() -> None:
    q = HANDOVER
    assert q.language == "en"
    assert [(s.id, s.text, s.construct) for s in q.statements] == [
        ("S1", "The robot contributed for the fluency of the interaction.", "fluency"),
        ("S2", "I was satisfied with the interaction.", "satisfaction"),
        ("S3", "The robot was committed to the task.", "team work"),
    ]
    assert (q.scale.min, q.scale.max) == (1, 9)
    assert [v for v, _ in q.scale.labels] == list(range(1, 10))
    assert q.scale.label(1) == "Fully disagree"
    assert q.scale.label(9) == "Fully agree"
    assert q.scale.label(5) == "Neither agree nor disagree"
    assert Questionnaire.from_dict(q.to_dict()) == q


def test_minimal_file_loads_by_path(tmp_path: Path) -> None:
    path = tmp_path / "mini.toml"
    path.write_text(MINIMAL)
    q = load_questionnaire(path)
    assert q.statement_ids == ("A", "B")
    assert q.scale.label(3) is None
    assert load_questionnaire("mini.toml", questionnaires_dir=tmp_path) == q


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ('id = "B"', 'id = "A"', "statements[1].id: duplicate 'A'"),
        ("max = 5", "max = 1", "scale: min (1) must be less than max (1)"),
        ('5 = "Yes"', '5 = "Yes"\n7 = "Beyond"', "scale.labels.7: outside the scale 1..5"),
        ('5 = "Yes"', '3 = "Mid"', "scale.labels.5: missing"),
        ('5 = "Yes"', 'x = "Yes"', "scale.labels.x: keys must be integers"),
        ('text = "First."', 'text = ""', "statements[0].text"),
        ('construct = "c2"', "", "statements[1].construct"),
        ('language = "en"', 'language = "English (UK)"', "language:"),
        ('language = "en"', "", "language: missing"),
        ('id = "q"', 'id = "q"\nauthor = "me"', "author: unknown field"),
        ('id = "A"', 'id = "A/1"', "statements[0].id"),
        ("min = 1", "min = 1.0", "scale.min: expected an integer"),
    ],
)
def test_invalid_definitions_name_file_and_field(tmp_path: Path, old: str, new: str, field: str) -> None:
    assert old in MINIMAL
    path = tmp_path / "bad.toml"
    path.write_text(MINIMAL.replace(old, new, 1))
    with pytest.raises(QuestionnaireError) as err:
        load_questionnaire(path)
    assert str(err.value).startswith(f"bad.toml: {field}"), str(err.value)


def test_no_statements_and_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.toml"
    path.write_text(MINIMAL.split("[[statements]]")[0])
    with pytest.raises(QuestionnaireError, match="empty.toml: statements"):
        load_questionnaire(path)
    with pytest.raises(QuestionnaireError, match="nope.toml: cannot read"):
        load_questionnaire("nope.toml", questionnaires_dir=tmp_path)


def test_valid_answers_come_back_in_statement_order() -> None:
    assert list(validate_answers(HANDOVER, {"S3": 9, "S1": 1, "S2": 5})) == ["S1", "S2", "S3"]


@pytest.mark.parametrize(
    ("answers", "problem"),
    [
        ({"S1": 5, "S2": 5}, "missing S3"),
        ({"S1": 5, "S2": 5, "S3": 5, "S4": 5}, "unknown statement 'S4'"),
        ({"S1": 5.0, "S2": 5, "S3": 5}, "S1: expected an integer, got 5.0 (float)"),
        ({"S1": "5", "S2": 5, "S3": 5}, "S1: expected an integer, got '5' (str)"),
        ({"S1": True, "S2": 5, "S3": 5}, "S1: expected an integer, got True (bool)"),
        ({"S1": None, "S2": 5, "S3": 5}, "S1: expected an integer"),
        ({"S1": 0, "S2": 5, "S3": 5}, "S1: 0 is outside the scale 1..9"),
        ({"S1": 5, "S2": 10, "S3": 5}, "S2: 10 is outside the scale 1..9"),
        ([5, 5, 5], "expected an object"),
    ],
)
def test_bad_answers_are_rejected_with_clear_messages(answers: object, problem: str) -> None:
    with pytest.raises(AnswerError) as err:
        validate_answers(HANDOVER, answers)
    assert problem in str(err.value)


def test_every_problem_is_listed_at_once() -> None:
    with pytest.raises(AnswerError) as err:
        validate_answers(HANDOVER, {"S1": 0, "S2": "x", "S9": 1})
    message = str(err.value)
    for part in ("missing S3", "unknown statement 'S9'", "S1: 0 is outside", "S2: expected an integer"):
        assert part in message
