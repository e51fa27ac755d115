"""The one reader and writer of leaderboard results: JSON Lines, one record per line.

A results file (``results.jsonl``) starts with a header line (``{"schema": ..., "created":
..., "machine": ..., "versions": ..., "config": ..., "run": ..., "command": ...}``) followed by
one line per scored cell (protocol, method, data set, condition, seed), in a stable order, so
``git diff`` of two runs shows which cells moved. Baselines of the regression gate use the same
format with the per-clip detail left out. Files of schema 1 (one JSON object) are still read.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, List, Optional

from mocapbench import io as outio
from mocapbench.errors import MocapbenchError

SCHEMA = 2
READABLE = (1, 2)
#: the fields that identify a record (the gate's key, the tables' rows)
IDENTITY = ("protocol", "dataset", "noise", "label")


def identity(record: Dict[str, Any]) -> tuple:
    """(protocol, data set, condition, row label) of a record; schema-1 records are blind rows.
    A cross-noise record's label names its fit noise too (``kalman <- gaps@3``)."""
    protocol = record.get("protocol", "blind")
    label = record.get("label", record.get("method"))
    if protocol == "cross":
        label = f"{label} <- {record.get('fit_noise')}"
    return (protocol, record["dataset"], record["noise"], label)


def label_of(method: str, params: Optional[Dict[str, Any]] = None) -> str:
    """A row's name: the method, with fixed parameters of a reference entry in brackets."""
    if not params:
        return method
    return f"{method}[{', '.join(f'{k}={v}' for k, v in sorted(params.items()))}]"


def dumps(results: Dict[str, Any]) -> str:
    """The JSON Lines text of ``results`` (strict JSON: a non-finite number is an error)."""
    header = {k: v for k, v in results.items() if k != "records"}
    header["schema"] = SCHEMA
    lines = [_line(header)] + [_line(r) for r in results.get("records", [])]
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


def write_results(path, results: Dict[str, Any], overwrite: bool = False) -> Path:
    """Write ``results`` as JSON Lines, atomically (:func:`mocapbench.io.write_atomic`)."""
    return outio.write_atomic(path, dumps(results), overwrite=overwrite)


def load_results(path) -> Dict[str, Any]:
    """A results or baseline file (schema 2 JSON Lines, or schema 1 JSON) as one dict with
    ``records``; a clear error naming the file and line for anything else."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MocapbenchError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise MocapbenchError(f"{path}: not a text file (expected mocapbench results)") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    if not lines:
        raise MocapbenchError(f"{path}: empty (expected mocapbench results)")
    try:
        first = json.loads(lines[0], parse_constant=_no_constant)
    except ValueError as exc:
        if len(lines) == 1:
            raise MocapbenchError(f"{path}: not valid JSON: {exc}") from None
        raise MocapbenchError(f"{path}:1: not valid JSON: {exc}") from None
    if not isinstance(first, dict) or first.get("schema") not in READABLE:
        raise MocapbenchError(f"{path}: not a mocapbench results file (schema {' or '.join(map(str, READABLE))})")
    if first["schema"] == 1:
        if "records" not in first:
            raise MocapbenchError(f"{path}: a schema-1 results file needs 'records'")
        return first
    records: List[Dict[str, Any]] = []
    for i, line in enumerate(lines[1:], start=2):
        try:
            rec = json.loads(line, parse_constant=_no_constant)
        except ValueError as exc:
            raise MocapbenchError(f"{path}:{i}: not valid JSON: {exc}") from None
        if not isinstance(rec, dict) or not {"dataset", "noise", "metrics"} <= set(rec):
            raise MocapbenchError(f"{path}:{i}: a record needs 'dataset', 'noise' and 'metrics'")
        records.append(rec)
    return {**first, "records": records}


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON")


__all__ = ["SCHEMA", "IDENTITY", "dumps", "identity", "label_of", "load_results", "write_results"]
