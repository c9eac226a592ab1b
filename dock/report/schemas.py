"""What the report reads of its JSON and CSV inputs, checked once: a wheelchair session summary (``neurehab
wheelchair --summary``), an optimiser folder's ``choice.json`` and ``sweep.csv`` rows.

These are files the report is handed, so they may be damaged or hostile; the report's sections read dozens of
their fields (the task table, the bus table, the budget's figures, the verdict, Table II). :func:`check_summary` walks
:data:`SUMMARY_SCHEMA` — the fields those sections read and their types — in a fixed order and returns the first
one that is missing or of the wrong type, naming its path in the document (``tasks[2].response.p99_us``) and the
value; the report's loader (:mod:`dock.report.sources`) refuses the file with it, in one line. Fields the report does not read are not checked,
so a newer chair's summary with more keys still reads. The dock imports nothing of ``firmware_sim``: this is the
report's side of the summary's format (:mod:`firmware_sim.summary` writes it).

A spec is a :class:`Field` per key of a mapping (``required``: the key must be there; otherwise only a value
that is there is checked); a value's kind is a :class:`Kind`, a nested mapping (a ``dict`` of fields), or a list
of one such (``[spec]``: every item).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, Union

from envs.config import MAX_EXACT_FLOAT_INT, shown


class Kind(enum.Enum):
    """A leaf's type: numbers are finite (JSON's NaN and Infinity are not figures), booleans are not numbers."""

    NUM = "a finite number (an integer up to 2^53)"
    REAL = "a number (an integer up to 2^53)"  #: NaN and the infinities too (an optimiser row's figure of no episodes)
    INT = "an integer of at most 2^53"
    STR = "a string"
    BOOL = "true or false"
    ANY = "any value"

    def accepts(self, value: Any) -> bool:
        if self is Kind.ANY:
            return True
        if self is Kind.BOOL:
            return isinstance(value, bool)
        if isinstance(value, bool):
            return False
        if self is Kind.INT:
            return isinstance(value, int) and abs(value) <= MAX_EXACT_FLOAT_INT
        if isinstance(value, int):  # an integer beyond 2^53 is no figure either (the plots take floats)
            return self in (Kind.NUM, Kind.REAL) and abs(value) <= MAX_EXACT_FLOAT_INT
        if self is Kind.REAL:
            return isinstance(value, float)
        if self is Kind.NUM:
            return isinstance(value, float) and math.isfinite(value)
        return isinstance(value, str)


Spec = Union[Kind, dict[str, "Field"], list]


@dataclass(frozen=True)
class Field:
    """One key of a mapping: its spec, whether it must be there, whether ``null`` stands for "none"."""

    spec: Spec
    required: bool = True
    nullable: bool = False


def _opt(spec: Spec, nullable: bool = True) -> Field:
    return Field(spec, required=False, nullable=nullable)


#: a statistic of the coprocessor's RL steps: null when the session made none
_STATS = {"min": Field(Kind.NUM), "mean": Field(Kind.NUM), "max": Field(Kind.NUM)}

#: The fields the report's sections read (timing, behaviour, budget check, sessions, verdict).
SUMMARY_SCHEMA: dict[str, Field] = {
    "tasks": Field([{
        "name": Field(Kind.STR), "priority": Field(Kind.INT), "jobs": Field(Kind.INT), "cpu_share": Field(Kind.NUM),
        "deadline_misses": Field(Kind.INT), "period_us": _opt(Kind.NUM), "predicted_wcrt_us": _opt(Kind.NUM),
        "response": _opt({k: Field(Kind.NUM) for k in ("min_us", "mean_us", "p99_us", "max_us")}),
    }]),
    "analysis": Field({"schedulable": Field(Kind.BOOL), "utilisation": Field(Kind.NUM),
                       "observed_utilisation": Field(Kind.NUM)}),
    "control": Field({"rl_steps": Field(Kind.INT), "deadline_us": Field(Kind.NUM), "deadline_misses": Field(Kind.INT),
                      "late_releases": _opt(Kind.INT, nullable=False)}),
    "time": Field({"kernel_s": Field(Kind.NUM), "wall_s": Field(Kind.NUM), "clock": Field(Kind.STR),
                   "lateness": _opt({"count": Field(Kind.INT), "mean_us": Field(Kind.NUM, nullable=True),
                                     "p99_us": Field(Kind.NUM, nullable=True),
                                     "max_us": Field(Kind.NUM, nullable=True)})}),
    "plant": Field({"pulses": Field(Kind.INT), "late_pulses": Field(Kind.INT), "max_lateness_us": Field(Kind.NUM)}),
    "bus": Field({
        "by_frame": Field([{"frame": Field(Kind.STR, nullable=True), "id": Field(Kind.INT), "count": Field(Kind.INT),
                            "load": Field(Kind.NUM)}]),
        "interface": Field(Kind.STR), "channel": Field(Kind.ANY), "bitrate": Field(Kind.INT), "load": Field(Kind.NUM),
        "frames": Field(Kind.INT), "malformed": Field(Kind.INT), "out_of_range": Field(Kind.INT)}),
    "coprocessor": Field({"inferences": _opt(Kind.INT), "spikes_per_rl_step": _opt(_STATS),
                          "time_steps_per_rl_step": _opt(_STATS), "latency_us": _opt(_STATS),
                          "energy_uj_per_inference": _opt(_STATS)}),
    "session": Field({"repetitions": _opt([{"return": _opt(Kind.NUM)}], nullable=False),
                      "repetitions_done": _opt(Kind.INT), "repetitions_target": _opt(Kind.INT)}),
    "stop_causes": _opt({}),
    "image": Field({"sha256": _opt(Kind.STR)}),
    "telemetry": _opt({"session": _opt(Kind.INT), "first_seq": _opt(Kind.INT), "last_seq": _opt(Kind.INT),
                       "recorded": _opt(Kind.INT)}),
    "outcome": _opt({"name": _opt(Kind.STR, nullable=False)}),
}


#: What the report reads of ``choice.json`` (the verdict line and the budget check read ``chosen``'s figures).
CHOICE_SCHEMA: dict[str, Field] = {
    "neuron": Field(Kind.STR), "tau": Field(Kind.INT), "rule": Field(Kind.ANY), "delta": Field(Kind.ANY),
    "baseline_return": Field(Kind.NUM), "threshold": Field(Kind.NUM),
    "chosen": _opt({k: _opt(Kind.REAL) for k in ("spikes_per_rl_step", "spikes_per_rl_step_max", "latency_us",
                                                 "latency_max_us", "energy_uj", "energy_max_uj")}),
}

#: Columns of a ``sweep.csv`` row that hold text; every other cell is a number or empty.
SWEEP_TEXT_COLUMNS = ("neuron", "source")
#: Columns of a run's ``metrics.csv`` the training curves read (every cell of it is a number or empty).
METRICS_COLUMNS = ("global_step", "episode_return")


def csv_row_fault(row: dict[Any, Any], where: str, text: tuple[str, ...] = (), required: tuple[str, ...] = ()) -> str | None:
    """The first cell of a parsed CSV row (:func:`dock.report.sources._num`'s values) that is not what its column
    holds: text in the ``text`` columns, a number or empty in every other; a ``required`` column must hold one."""
    if None in row:  # csv's key for the cells beyond the header
        return f"{where} has more cells than the header"
    for key in required:
        if row.get(key) is None:
            return f"{where} has no {key}"
    for key, value in row.items():
        if value is not None and key not in text and not Kind.REAL.accepts(value):
            return f"{where}, column {key}, is {shown(value)}, not {Kind.REAL.value}"
    return None


def schema_fault(doc: Any, spec: Spec = None, where: str = "") -> str | None:  # type: ignore[assignment]
    """The first way ``doc`` breaks ``spec`` (default :data:`SUMMARY_SCHEMA`), as ``"PATH is …"``; None if none."""
    spec = SUMMARY_SCHEMA if spec is None else spec
    stack: list[tuple[Any, Spec, str]] = [(doc, spec, where)]
    while stack:  # depth first, keys in the schema's order: the first fault is always the same one
        value, sp, path = stack.pop()
        name = path or "the summary"
        if isinstance(sp, Kind):
            if not sp.accepts(value):
                return f"{name} is {shown(value)}, not {sp.value}"
        elif isinstance(sp, list):
            if not isinstance(value, list):
                return f"{name} is {shown(value)}, not a list"
            stack.extend((item, sp[0], f"{path}[{i}]") for i, item in reversed(list(enumerate(value))))
        else:
            if not isinstance(value, dict):
                return f"{name} is {shown(value)}, not a mapping"
            if not sp:  # a mapping of anything to numbers (the stop causes' counts)
                bad = next((k for k, v in value.items() if not Kind.NUM.accepts(v)), None)
                if bad is not None:
                    return f"{path}.{bad} is {shown(value[bad])}, not a finite number"
                continue
            children = []
            for key, f in sp.items():
                sub = f"{path}.{key}" if path else key
                if key not in value:
                    if f.required:
                        return f"{sub} is missing"
                    continue
                if value[key] is None and f.nullable:
                    continue
                children.append((value[key], f.spec, sub))
            stack.extend(reversed(children))
    return None
