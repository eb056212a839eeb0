"""viser front-ends of the study: scene streaming, the participant view, the experimenter dashboard.

The only package of the project that imports viser. Public names, re-exported one by one:

- ``serve(study, host, port, experimenter_port, ...) -> WebApp``: both servers in one process;
- ``Activity`` (the protocol a session loop ticks) and ``RoundFactory`` (``make_round(world, task,
  behavior, hand_source, recorder_path, seed) -> Activity``, the hook for ``app.handover``);
- ``PracticeActivity``: free practice (hand follows the input, robot holds its pose, bar floats);
- ``GeomTable``/``SceneStream``/``Snapshot``: the MuJoCo model as batched viser meshes;
- ``Session``/``SessionManager``/``SessionConfig``/``Command``: one loop thread per participant.

``app.web.testing`` holds a viser websocket protocol client and a placeholder round, for tests and
benchmarks only.
"""

from app.web._activity import (
    STATUS_KEYS,
    Activity,
    PracticeActivity,
    RoundFactory,
    RoundRunnerMissing,
    default_round_factory,
)
from app.web._participant import CODE_STORAGE_KEY, EyeCamera, participant_text
from app.web._scene import GeomTable, SceneStream, Snapshot
from app.web._server import SceneWorker, WebApp, serve
from app.web._session import Command, Event, HandFeed, JoinError, Session, SessionConfig, SessionManager

__all__ = [
    "CODE_STORAGE_KEY",
    "STATUS_KEYS",
    "Activity",
    "Command",
    "Event",
    "EyeCamera",
    "GeomTable",
    "HandFeed",
    "JoinError",
    "PracticeActivity",
    "RoundFactory",
    "RoundRunnerMissing",
    "SceneStream",
    "SceneWorker",
    "Session",
    "SessionConfig",
    "SessionManager",
    "Snapshot",
    "WebApp",
    "default_round_factory",
    "participant_text",
    "serve",
]
