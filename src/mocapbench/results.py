"""The one reader and writer of leaderboard results: typed records, JSON Lines, one record per line.

A results file (``results.jsonl``) starts with a header line (:class:`Header`: ``{"schema": ...,
"created": ..., "machine": ..., "versions": ..., "config": ..., "timing": ..., "run": ...,
"command": ...}``) followed by one line per scored cell (:class:`Record`: protocol, method, data
set, condition, seed), in a stable order, so ``git diff`` of two runs shows which cells moved.
Baselines of the regression gate and the committed summary use the same format with the per-clip
detail left out (:meth:`Results.summary`). Files of schema 1 (one JSON object) are still read.

:data:`SCHEMA` is the version written; it is defined here and nowhere else.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Tuple

from mocapbench import io as outio
from mocapbench.errors import MocapbenchError

#: the schema written; :data:`READABLE` lists the ones read
SCHEMA = 2
READABLE = (1, 2)

Identity = Tuple[str, str, str, str]


class _Check:
    """A field's type check and how an error names the expected type."""

    def __init__(self, test: Callable[[Any], bool], what: str, nullable: bool = False):
        self.test, self.what, self.nullable = test, what + (" or null" if nullable else ""), nullable

    def __call__(self, value) -> bool:
        return (self.nullable and value is None) or self.test(value)

    def or_null(self) -> "_Check":
        return _Check(self.test, self.what, nullable=True)


_NUMBER = _Check(lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), "a number")
_INTEGER = _Check(lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer")
_TEXT = _Check(lambda v: isinstance(v, str), "a string")
_FLAG = _Check(lambda v: isinstance(v, bool), "true or false")
_OBJECT = _Check(lambda v: isinstance(v, dict), "an object")
_PLAIN_NUMBERS = {float, int}  # exact types: a bool is an int subclass, and no number


@dataclass(frozen=True, kw_only=True)
class Record:
    """One scored cell: a (protocol, row, data set, condition, seed) and its metrics.

    Fields are declared in the order a results line holds them. Two shapes exist: a run's
    record, with the per-clip detail (``clips``) and the run's details of the cell (``scenario``,
    ``severity``, ``fit_noise``, ``fps``, ``frames``, ``fit_seconds``, ``fit_key``, ``tuned``), and
    a summary record (:meth:`summary`, what baselines keep), which has none of them. ``training``
    (a learned model's report of its training budget) is written only where there is one.
    """

    protocol: str = "blind"
    method: str
    label: str  #: the row's name: the method, with a reference entry's fixed parameters in brackets
    params: Dict[str, Any] = field(default_factory=dict)
    dataset: str
    train_dataset: Optional[str] = None
    noise: str  #: the test condition
    scenario: Optional[str] = None
    severity: Optional[int] = None
    fit_noise: Optional[str] = None  #: the noise the method was tuned (or trained) on
    seed: int
    causal: bool
    fps: Optional[float] = None  #: frames/s measured while scoring
    frames: Optional[int] = None
    fit_seconds: Optional[float] = None
    fit_key: Optional[str] = None  #: the cache key of the fitted model
    tuned: Optional[Dict[str, Any]] = None  #: the tuner's chosen values (``stage.param`` after the first stage)
    metrics: Dict[str, float]  #: each metric's mean over the test clips
    clips: Optional[Dict[str, Dict[str, float]]] = None  #: {clip: {metric: value}}
    training: Optional[Dict[str, Any]] = None

    @property
    def identity(self) -> Identity:
        """(protocol, data set, condition, row label): the gate's key and the tables' row. A
        cross-noise record's label names its fit noise too (``kalman <- gaps@3``)."""
        label = f"{self.label} <- {self.fit_noise}" if self.protocol == "cross" else self.label
        return (self.protocol, self.dataset, self.noise, label)

    @property
    def detailed(self) -> bool:
        """Whether this is a run's record (per-clip detail) rather than a summary record."""
        return self.clips is not None

    def summary(self) -> "Record":
        """The record as a baseline keeps it: identity, condition, causality and mean metrics
        (a cross-noise record keeps its fit noise: its identity names it)."""
        cleared = {name: None for name in DETAIL_FIELDS}
        if self.protocol == "cross":
            cleared["fit_noise"] = self.fit_noise
        return replace(self, **cleared, training=None)

    def to_dict(self) -> Dict[str, Any]:
        """The record's JSON object, in field order; a summary record leaves out the detail
        fields, and ``training`` is left out where there is none. The values are the record's
        own (not copies)."""
        if self.detailed:
            names = _RUN_ORDER
        elif self.fit_noise is not None:
            names = SUMMARY_FIELDS[:-1] + ("fit_noise",) + SUMMARY_FIELDS[-1:]
        else:
            names = SUMMARY_FIELDS
        out = {name: getattr(self, name) for name in names}
        if self.training is not None:
            out["training"] = self.training
        return out

    @classmethod
    def from_dict(cls, d: Any, where: str = "record", schema: int = SCHEMA) -> "Record":
        """A record from its JSON object, checked: a missing, unknown or ill-typed field is a
        :class:`MocapbenchError` naming ``where`` (``file:line``) and the field. A schema-1
        record (no protocol, label or condition details) is a blind row labelled by its method."""
        if not isinstance(d, dict):
            raise MocapbenchError(f"{where}: a record is a JSON object, got {_kind(d)}")
        if schema == 1:
            d = _from_schema_1(d, where)
        unknown = [k for k in d if k not in _FIELD_NAMES]
        if unknown:
            raise MocapbenchError(f"{where}: unknown record field {unknown[0]!r}")
        for name in SUMMARY_FIELDS:
            if name not in d:
                raise MocapbenchError(f"{where}: a record needs {name!r}")
        detailed = "clips" in d
        for name in DETAIL_FIELDS:
            if detailed and name not in d:
                raise MocapbenchError(f"{where}: a record with per-clip detail ('clips') needs {name!r}")
            if not detailed and name in d and name not in _SUMMARY_MAY_KEEP:
                raise MocapbenchError(f"{where}: {name!r} comes with per-clip detail, but the record has no 'clips'")
        for name, value in d.items():
            check = _CHECKS[name]
            if not check(value):
                raise MocapbenchError(f"{where}: record field {name!r} must be {check.what}, got {_kind(value)}")
        _check_numbers(d["metrics"], f"{where}: metric")
        if detailed:
            for clip, values in d["clips"].items():
                if not isinstance(values, dict):
                    raise MocapbenchError(f"{where}: clip {clip!r} must be an object of metrics, got {_kind(values)}")
                _check_numbers(values, f"{where}: clip {clip!r}: metric")
        return cls(**d)


#: the fields every record has, in order (what a summary record holds)
SUMMARY_FIELDS = ("protocol", "method", "label", "params", "dataset", "train_dataset", "noise", "seed", "causal",
                  "metrics")
#: the fields only a run's record has (with its per-clip detail)
DETAIL_FIELDS = ("scenario", "severity", "fit_noise", "fps", "frames", "fit_seconds", "fit_key", "tuned", "clips")
#: detail a summary record keeps where its identity needs it (a cross-noise record's fit noise)
_SUMMARY_MAY_KEEP = ("fit_noise",)
_FIELD_NAMES = tuple(f.name for f in fields(Record))
_RUN_ORDER = tuple(n for n in _FIELD_NAMES if n != "training")
_CHECKS: Dict[str, _Check] = {
    "protocol": _TEXT, "method": _TEXT, "label": _TEXT, "params": _OBJECT, "dataset": _TEXT,
    "train_dataset": _TEXT.or_null(), "noise": _TEXT, "scenario": _TEXT.or_null(), "severity": _INTEGER.or_null(),
    "fit_noise": _TEXT.or_null(), "seed": _INTEGER, "causal": _FLAG, "fps": _NUMBER.or_null(),
    "frames": _INTEGER.or_null(), "fit_seconds": _NUMBER.or_null(), "fit_key": _TEXT.or_null(),
    "tuned": _OBJECT.or_null(), "metrics": _OBJECT, "clips": _OBJECT, "training": _OBJECT,
}


def _from_schema_1(d: Dict[str, Any], where: str) -> Dict[str, Any]:
    """A schema-1 record in schema-2 terms: a blind row named by its method."""
    if "method" not in d:
        raise MocapbenchError(f"{where}: a record needs 'method'")
    out = {"protocol": "blind", "label": d["method"], **d}
    if "clips" in out:
        for name in DETAIL_FIELDS:
            out.setdefault(name, None)
    return out


def _check_numbers(values: Dict[str, Any], what: str) -> None:
    if set(map(type, values.values())) <= _PLAIN_NUMBERS:  # the usual case, checked fast
        return
    for name, v in values.items():
        if not _NUMBER(v):
            raise MocapbenchError(f"{what} {name!r} must be a number, got {_kind(v)}")


def _kind(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, (bool, int, float)):
        return json.dumps(value)
    if isinstance(value, str):
        return repr(value) if len(value) <= 40 else f"a string of {len(value)} characters"
    return {dict: "an object", list: "a list"}.get(type(value), type(value).__name__)


@dataclass(frozen=True, kw_only=True)
class Header:
    """The first line of a results file: where and how a run was made.

    A run's header holds every field it has (``schema`` first); a summary header (baselines,
    :meth:`Results.summary`) holds only ``created`` and ``versions``, then ``schema``: the order
    baselines have always been written in, so a committed baseline reads and writes back byte
    for byte. ``schema`` is the version a file was read as; :data:`SCHEMA` is always written.
    """

    schema: int = SCHEMA
    created: Optional[str] = None
    machine: Optional[Dict[str, Any]] = None
    versions: Optional[Dict[str, str]] = None
    config: Optional[Dict[str, Any]] = None  #: the run's config (:class:`mocapbench.leaderboard.Config` as JSON)
    timing: Optional[Dict[str, Any]] = None  #: the timing pass: ``{"how": ..., "rows": {dataset: {label: fps}}}``
    run: Optional[Dict[str, Any]] = None  #: fits and cells planned and computed
    command: Optional[str] = None  #: the command line that made the run

    def summary(self) -> "Header":
        return Header(created=self.created, versions=self.versions)

    @property
    def is_summary(self) -> bool:
        return all(getattr(self, name) is None for name in _RUN_HEADER)

    def to_dict(self) -> Dict[str, Any]:
        if self.is_summary:
            return {"created": self.created, "versions": self.versions, "schema": SCHEMA}
        out: Dict[str, Any] = {"schema": SCHEMA, "created": self.created}
        if self.machine is not None:
            out["machine"] = self.machine
        out["versions"] = self.versions
        for name in ("config", "timing", "run", "command"):
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        return out

    @classmethod
    def from_dict(cls, d: Dict[str, Any], where: str = "header") -> "Header":
        """A header from its JSON object (``records`` of a schema-1 file aside), checked like a record."""
        if not isinstance(d, dict) or d.get("schema") not in READABLE:
            raise MocapbenchError(f"{where}: not a mocapbench results file (schema {' or '.join(map(str, READABLE))})")
        values = {k: v for k, v in d.items() if not (k == "records" and d["schema"] == 1)}
        for name, value in values.items():
            check = _HEADER_CHECKS.get(name)
            if check is None:
                raise MocapbenchError(f"{where}: unknown header field {name!r}")
            if not check(value):
                raise MocapbenchError(f"{where}: header field {name!r} must be {check.what}, got {_kind(value)}")
        return cls(**values)


_RUN_HEADER = ("machine", "config", "timing", "run", "command")
_HEADER_CHECKS: Dict[str, _Check] = {
    "schema": _INTEGER, "created": _TEXT.or_null(), "machine": _OBJECT.or_null(), "versions": _OBJECT.or_null(),
    "config": _OBJECT.or_null(), "timing": _OBJECT.or_null(), "run": _OBJECT.or_null(), "command": _TEXT.or_null(),
}


@dataclass(frozen=True)
class Results:
    """A header and its records, as a results or baseline file holds them."""

    header: Header
    records: Tuple[Record, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "records", tuple(self.records))

    def summary(self) -> "Results":
        """What a baseline keeps: the records' identities and mean metrics (no per-clip detail)."""
        return Results(self.header.summary(), [r.summary() for r in self.records])


def label_of(method: str, params: Optional[Dict[str, Any]] = None) -> str:
    """A row's name: the method, with fixed parameters of a reference entry in brackets."""
    if not params:
        return method
    return f"{method}[{', '.join(f'{k}={v}' for k, v in sorted(params.items()))}]"


def dumps(results: Results) -> str:
    """The JSON Lines text of ``results`` (strict JSON: a non-finite number is an error)."""
    lines = [_line(results.header.to_dict())] + [_line(r.to_dict()) for r in results.records]
    return "\n".join(lines) + "\n"


def _line(obj: Dict[str, Any]) -> str:
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False, default=_plain)
    except ValueError as exc:
        raise MocapbenchError(f"results hold a value JSON cannot represent ({exc}): "
                              "a metric was NaN or infinite") from None


def _plain(value):
    if isinstance(value, tuple):
        return list(value)
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON")


def write_results(path, results: Results, overwrite: bool = False) -> Path:
    """Write ``results`` as JSON Lines, atomically (:func:`mocapbench.io.write_atomic`)."""
    return outio.write_atomic(path, dumps(results), overwrite=overwrite)


def load_results(path) -> Results:
    """A results or baseline file (schema 2 JSON Lines, or schema 1 JSON) as typed records; a
    clear error naming the file and line (the record, in a schema-1 file) for anything else."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MocapbenchError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise MocapbenchError(f"{path}: not a text file (expected mocapbench results)") from None
    lines = [(i, ln) for i, ln in enumerate(text.splitlines(), start=1) if ln.strip()]
    if not lines:
        raise MocapbenchError(f"{path}: empty (expected mocapbench results)")
    first_no, first_line = lines[0]
    try:
        first = json.loads(first_line, parse_constant=_no_constant)
    except ValueError as exc:
        if len(lines) == 1:
            raise MocapbenchError(f"{path}: not valid JSON: {exc}") from None
        raise MocapbenchError(f"{path}:{first_no}: not valid JSON: {exc}") from None
    if not isinstance(first, dict) or first.get("schema") not in READABLE:
        raise MocapbenchError(f"{path}: not a mocapbench results file (schema {' or '.join(map(str, READABLE))})")
    if first["schema"] == 1:
        if not isinstance(first.get("records"), list):
            raise MocapbenchError(f"{path}: a schema-1 results file needs 'records' (a list)")
        header = Header.from_dict(first, where=str(path))
        return Results(header, [Record.from_dict(r, where=f"{path}: record {i}", schema=1)
                                for i, r in enumerate(first["records"], start=1)])
    header = Header.from_dict(first, where=f"{path}:{first_no}")
    records = []
    for i, line in lines[1:]:
        try:
            rec = json.loads(line, parse_constant=_no_constant)
        except ValueError as exc:
            raise MocapbenchError(f"{path}:{i}: not valid JSON: {exc}") from None
        records.append(Record.from_dict(rec, where=f"{path}:{i}"))
    return Results(header, records)


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON")


__all__ = ["DETAIL_FIELDS", "Header", "READABLE", "Record", "Results", "SCHEMA", "SUMMARY_FIELDS", "dumps",
           "label_of", "load_results", "write_results"]
