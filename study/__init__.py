"""The experiment, free of simulation and UI: study definition, schedules, questionnaires, the
participant store, the MCAP round recorder and the CSV export. Never imports app/, MuJoCo or viser."""

from study.config import DEFAULT_STUDY, Condition, StudyConfig, StudyConfigError, load_study
from study.export import ExportReport, export_csv
from study.questionnaire import (
    AnswerError,
    Questionnaire,
    QuestionnaireError,
    load_questionnaire,
    validate_answers,
)
from study.recorder import RecorderError, RoundRecorder, SalvageReport, read_round, salvage
from study.schedule import Round, Schedule, ScheduleError, make_schedule, williams_rows
from study.store import AnsweredRound, Participant, RoundAttempt, StoreError, StudyStore

__all__ = [
    "DEFAULT_STUDY",
    "AnswerError",
    "AnsweredRound",
    "Condition",
    "ExportReport",
    "Participant",
    "Questionnaire",
    "QuestionnaireError",
    "RecorderError",
    "Round",
    "RoundAttempt",
    "RoundRecorder",
    "SalvageReport",
    "Schedule",
    "ScheduleError",
    "StoreError",
    "StudyConfig",
    "StudyConfigError",
    "StudyStore",
    "export_csv",
    "load_questionnaire",
    "load_study",
    "make_schedule",
    "read_round",
    "salvage",
    "validate_answers",
    "williams_rows",
]
