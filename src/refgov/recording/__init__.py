"""Rerun recordings of refgov runs (see :mod:`refgov.recording.recorder` for the entity
paths).

``write_recording`` writes one run; ``RecordingData`` (with an optional
``GovernorTrace``, itself with an optional ``NslTrace`` and ``RobustTrace``, and an
optional ``ArmGeoms``) is what it takes; ``RecordingError`` is raised on
inconsistent data. Modules: ``data`` (the dataclasses), ``validation`` (their
validation), ``style`` (colours and send helpers), ``ranges`` (where the time plots
open: the transient window, value ranges, legend corners), ``prediction`` (the
prediction plots), ``governor`` (the governor's entities), ``robust`` (the robust
governor's set predictions), ``views`` (the views), ``blueprint`` (the default layout),
``scenario`` (the scenario text and the keys), ``recorder`` (the writer, on top).
"""

from __future__ import annotations

from refgov.recording.data import (
    GEOM_KINDS,
    RESERVED_JOINT_NAMES,
    ArmGeoms,
    GovernorTrace,
    NslTrace,
    RecordingData,
    RecordingError,
    RobustTrace,
)
from refgov.recording.recorder import write_recording
from refgov.recording.style import TIMELINE

__all__ = [
    "GEOM_KINDS",
    "RESERVED_JOINT_NAMES",
    "TIMELINE",
    "ArmGeoms",
    "GovernorTrace",
    "NslTrace",
    "RecordingData",
    "RecordingError",
    "RobustTrace",
    "write_recording",
]
