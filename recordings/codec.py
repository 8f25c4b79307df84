"""Map the stream types to MCAP topics and protobuf bytes, and back."""

from __future__ import annotations

from typing import Any

from recordings import schema
from recordings.types import Event, EventKind, ResultRow, Sample, SignalBlock

EVENTS_TOPIC = "/events"
RESULTS_TOPIC = "/results"
SIGNAL_PREFIX = "/signals/"
PLANT_PREFIX = "/plant/"

RUN_RECORD = "harpoon.run"
STATUS_RECORD = "harpoon.status"
FORMAT_VERSION = "1"
LIBRARY = "harpoon-bench"

SIGNAL_SCHEMA = f"{schema.PACKAGE}.SignalBlock"
EVENT_SCHEMA = f"{schema.PACKAGE}.Event"
RESULT_SCHEMA = f"{schema.PACKAGE}.ResultRow"


def split_signal_topic(topic: str) -> tuple[str, bool]:
    """Return (channel, plant) of a signal topic; ValueError for any other topic."""
    for prefix, plant in ((SIGNAL_PREFIX, False), (PLANT_PREFIX, True)):
        name = topic.removeprefix(prefix)
        if name != topic and name and not name.startswith("/"):
            return name, plant
    raise ValueError(f"topic {topic!r}: not {SIGNAL_PREFIX}<channel> or {PLANT_PREFIX}<channel>")


def encode(sample: Event | ResultRow) -> bytes:
    """Serialize an event or result row (signal blocks go through schema.encode_signal_block)."""
    if isinstance(sample, Event):
        return schema.CLASSES["Event"](
            t_ns=sample.t_ns,
            kind=sample.kind.value,
            name=sample.name,
            value=sample.value,
            number=sample.number,
            detail=sample.detail,
        ).SerializeToString()
    msg: Any = schema.CLASSES["ResultRow"](
        t_ns=sample.t_ns,
        engagement=sample.engagement,
        verdict={None: "", True: "pass", False: "fail"}[sample.passed],
        reason=sample.reason,
    )
    for name, value in sample.values.items():
        msg.fields.add(name=name, value=value, unit=sample.units.get(name, ""))
    data: bytes = msg.SerializeToString()
    return data


def decode(schema_name: str, topic: str, data: bytes) -> Sample:
    """Parse one message of a known schema; raise ValueError or DecodeError if it is not."""
    if schema_name == SIGNAL_SCHEMA:
        channel, unit, t_ns, values = schema.decode_signal_block(data)
        plant = topic.startswith(PLANT_PREFIX)
        prefix = PLANT_PREFIX if plant else SIGNAL_PREFIX
        return SignalBlock(channel or topic.removeprefix(prefix), unit, t_ns, values, plant)
    if schema_name == EVENT_SCHEMA:
        e: Any = schema.CLASSES["Event"].FromString(data)
        return Event(e.t_ns, EventKind(e.kind), e.name, e.value, e.number, e.detail)
    if schema_name == RESULT_SCHEMA:
        r: Any = schema.CLASSES["ResultRow"].FromString(data)
        verdict = {"": None, "pass": True, "fail": False}[r.verdict]
        return ResultRow(
            r.t_ns,
            r.engagement,
            {f.name: f.value for f in r.fields},
            {f.name: f.unit for f in r.fields},
            verdict,
            r.reason,
        )
    raise ValueError(f"unknown schema {schema_name!r}")
