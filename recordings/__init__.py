"""MCAP recording, reading, Rerun export and replay of bench runs.

The stream types (``SignalBlock``, ``Event``, ``ResultRow``) are what the bench emits;
``Recorder`` writes them, ``read`` loads a file, ``recover`` finishes a file a crash left
open, ``replay`` serves one back, ``recordings.rerun_export`` shows one in Rerun.
"""

from recordings.reader import AttachedFile, Recording, read
from recordings.recover import recover
from recordings.replay import replay
from recordings.types import (
    Event,
    EventKind,
    Metadata,
    RecordingError,
    ResultRow,
    RunState,
    RunStatus,
    Sample,
    SignalBlock,
    signal_topic,
)
from recordings.writer import Recorder

__all__ = [
    "AttachedFile",
    "Event",
    "EventKind",
    "Metadata",
    "Recorder",
    "Recording",
    "RecordingError",
    "ResultRow",
    "RunState",
    "RunStatus",
    "Sample",
    "SignalBlock",
    "read",
    "recover",
    "replay",
    "signal_topic",
]
