"""Typed result records: exact JSON Lines round trips, validation naming file and line, schema 1."""

import json
from dataclasses import fields, replace
from pathlib import Path

import pytest

from mocapbench import gate, results
from mocapbench.cli import main
from mocapbench.errors import MocapbenchError
from mocapbench.results import (DETAIL_FIELDS, SCHEMA, SUMMARY_FIELDS, Header, Record, Results, dumps, load_results,
                                write_results)

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = [ROOT / "bench" / "ci_baseline.jsonl", ROOT / "bench" / "results" / "summary.jsonl"]
LOCAL_RESULTS = ROOT / "bench" / "results" / "results.jsonl"  # gitignored: present where the leaderboard ran


def _run_record(**kw):
    base = dict(protocol="blind", method="kalman", label="kalman", params={}, dataset="synthetic",
                train_dataset="synthetic", noise="paper", scenario="paper", severity=None, fit_noise="train-mix",
                seed=0, causal=False, fps=1234.5, frames=300, fit_seconds=0.25, fit_key="abc", tuned={"q": 0.1},
                metrics={"mse": 0.5, "lag": -1}, clips={"a": {"mse": 0.25, "lag": -1}, "b": {"mse": 0.75, "lag": -1}})
    base.update(kw)
    return base


# A small run-style file by hand: a header with every field, a plain record, a cross-noise record with a
# severity, and a learned row's record with its training report.
FIXTURE = "\n".join(json.dumps(x, separators=(",", ":")) for x in [
    {"schema": SCHEMA, "created": "2026-01-01 00:00:00 UTC", "machine": {"cpus": 2}, "versions": {"numpy": "2.0"},
     "config": {"baseline": "identity"}, "timing": {}, "run": {"fits": 1, "fits_run": 1, "cells": 3, "cells_run": 3},
     "command": "mocapbench leaderboard --quick"},
    _run_record(),
    _run_record(protocol="cross", noise="gaps@3", scenario="gaps", severity=3, fit_noise="paper", fit_seconds=None),
    {**_run_record(method="gru-1x512", label="gru-1x512", causal=True, tuned={}), "training": {"note": "short"}},
]) + "\n"


@pytest.fixture()
def fixture_path(tmp_path):
    path = tmp_path / "results.jsonl"
    path.write_text(FIXTURE)
    return path


def _lines(path):
    return [ln for ln in Path(path).read_text().splitlines() if ln.strip()]


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_every_committed_baseline_line_round_trips(path, tmp_path):
    lines = _lines(path)
    header = json.loads(lines[0])
    assert Header.from_dict(header).to_dict() == header
    assert list(Header.from_dict(header).to_dict()) == list(header)
    for i, line in enumerate(lines[1:], start=2):
        d = json.loads(line)
        assert Record.from_dict(d, where=f"{path.name}:{i}").to_dict() == d
    # and the whole file, byte for byte, through load and write
    out = write_results(tmp_path / "back.jsonl", load_results(path))
    assert out.read_bytes() == path.read_bytes()


@pytest.mark.skipif(not LOCAL_RESULTS.exists(), reason="bench/results/results.jsonl (gitignored) is not here: "
                                                       "the committed leaderboard has not been run on this machine")
def test_the_full_results_round_trip_and_summarise_to_the_committed_summary():
    text = LOCAL_RESULTS.read_text()
    loaded = load_results(LOCAL_RESULTS)
    assert dumps(loaded) == text
    summary = COMMITTED[1].read_text()
    if json.loads(summary.splitlines()[0])["created"] == loaded.header.created:  # made from this run
        assert dumps(loaded.summary()) == summary


def test_a_small_fixture_round_trips_byte_for_byte(fixture_path):
    loaded = load_results(fixture_path)
    assert dumps(loaded) == FIXTURE
    plain, cross, learned = loaded.records
    assert plain.identity == ("blind", "synthetic", "paper", "kalman")
    assert cross.identity == ("cross", "synthetic", "gaps@3", "kalman <- paper")
    assert (cross.scenario, cross.severity, cross.fit_seconds) == ("gaps", 3, None)
    assert learned.training == {"note": "short"} and plain.training is None
    assert list(plain.to_dict()) == [f.name for f in fields(Record) if f.name != "training"]
    assert list(learned.to_dict())[-1] == "training"
    assert loaded.header.command == "mocapbench leaderboard --quick" and loaded.header.timing == {}


def test_a_summary_keeps_the_identity_and_mean_metrics_in_the_baseline_order(fixture_path):
    summary = load_results(fixture_path).summary()
    text = dumps(summary).splitlines()
    assert text[0] == '{"created":"2026-01-01 00:00:00 UTC","versions":{"numpy":"2.0"},"schema":%d}' % SCHEMA
    plain, cross, learned = (json.loads(line) for line in text[1:])
    assert list(plain) == list(learned) == list(SUMMARY_FIELDS)
    # a cross-noise record keeps its fit noise, which its identity names (just before the metrics)
    assert list(cross) == list(SUMMARY_FIELDS[:-1]) + ["fit_noise", "metrics"] and cross["fit_noise"] == "paper"
    assert [r.identity for r in summary.records] == [r.identity for r in load_results(fixture_path).records]
    assert [r.metrics for r in summary.records] == [r.metrics for r in load_results(fixture_path).records]
    assert gate.baseline_of(load_results(fixture_path)) == summary
    assert load_results(_write(fixture_path.parent / "s.jsonl", "\n".join(text) + "\n")) == summary


def _write(path, text):
    path.write_text(text)
    return path


def _broken(tmp_path, line_no, change):
    """The fixture with the record on ``line_no`` changed by ``change(dict)``."""
    lines = FIXTURE.splitlines()
    d = json.loads(lines[line_no - 1])
    change(d)
    lines[line_no - 1] = json.dumps(d)
    return _write(tmp_path / "broken.jsonl", "\n".join(lines) + "\n")


def test_a_record_missing_its_noise_names_the_file_and_line(tmp_path):
    path = _broken(tmp_path, 3, lambda d: d.pop("noise"))
    with pytest.raises(MocapbenchError, match=f"^{path}:3: a record needs 'noise'$"):
        load_results(path)


def test_a_wrong_typed_metric_names_the_file_line_and_metric(tmp_path):
    path = _broken(tmp_path, 2, lambda d: d["metrics"].update(lag="-1"))
    with pytest.raises(MocapbenchError, match=f"^{path}:2: metric 'lag' must be a number, got '-1'$"):
        load_results(path)
    path = _broken(tmp_path, 4, lambda d: d["clips"]["b"].update(mse=None))
    with pytest.raises(MocapbenchError, match=f"^{path}:4: clip 'b': metric 'mse' must be a number, got null$"):
        load_results(path)
    path = _broken(tmp_path, 2, lambda d: d["metrics"].update(mse=True))  # a JSON true is no number
    with pytest.raises(MocapbenchError, match=f"{path}:2: metric 'mse' must be a number, got true"):
        load_results(path)


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(seed="0"), "record field 'seed' must be an integer, got '0'"),
    (lambda d: d.update(causal=1), "record field 'causal' must be true or false, got 1"),
    (lambda d: d.update(severity="3"), "record field 'severity' must be an integer or null, got '3'"),
    (lambda d: d.update(metrics=[1.0]), "record field 'metrics' must be an object, got a list"),
    (lambda d: d.update(colour="red"), "unknown record field 'colour'"),
    (lambda d: d.update(clips=None), "record field 'clips' must be an object, got null"),
    (lambda d: d.update(training=None), "record field 'training' must be an object, got null"),
    (lambda d: d.pop("fit_key"), "a record with per-clip detail ('clips') needs 'fit_key'"),
    (lambda d: d.pop("clips"), "'scenario' comes with per-clip detail, but the record has no 'clips'"),
])
def test_ill_formed_records_are_named(tmp_path, change, message):
    path = _broken(tmp_path, 2, change)
    with pytest.raises(MocapbenchError) as err:
        load_results(path)
    assert str(err.value) == f"{path}:2: {message}"


def test_a_bad_header_names_its_line(tmp_path):
    path = _write(tmp_path / "h.jsonl", '{"schema":2,"created":7}\n')
    with pytest.raises(MocapbenchError, match=f"^{path}:1: header field 'created' must be a string or null, got 7$"):
        load_results(path)
    path = _write(tmp_path / "h.jsonl", '{"schema":3}\n')
    with pytest.raises(MocapbenchError, match="not a mocapbench results file"):
        load_results(path)


def test_schema_1_files_read_as_blind_rows_named_by_their_method(tmp_path):
    old = {"schema": 1, "created": "then", "machine": {}, "versions": {}, "config": {}, "run": {},
           "records": [{"method": "kalman", "params": {}, "dataset": "synthetic", "train_dataset": "synthetic",
                        "noise": "paper", "seed": 0, "causal": False, "fps": 10.0, "frames": 30, "fit_seconds": 1.0,
                        "fit_key": "k", "metrics": {"mse": 2.0}, "clips": {"a": {"mse": 2.0}}},
                       {"method": "identity", "params": {}, "dataset": "synthetic", "train_dataset": "synthetic",
                        "noise": "paper", "seed": 0, "causal": True, "metrics": {"mse": 4.0}}]}
    path = _write(tmp_path / "old.json", json.dumps(old))
    loaded = load_results(path)
    assert loaded.header.schema == 1
    kalman, ident = loaded.records
    assert kalman.identity == ("blind", "synthetic", "paper", "kalman") and kalman.fit_key == "k"
    assert kalman.scenario is None and kalman.tuned is None and not ident.detailed
    # written back, it is a schema-2 file whose baseline names the protocol (not null)
    back = load_results(write_results(tmp_path / "new.jsonl", loaded))
    assert back.header.schema == SCHEMA and back.records == loaded.records
    assert [json.loads(ln)["protocol"] for ln in dumps(loaded.summary()).splitlines()[1:]] == ["blind", "blind"]
    bad = {**old, "records": [{k: v for k, v in old["records"][0].items() if k != "metrics"}]}
    with pytest.raises(MocapbenchError, match=r"old.json: record 1: a record needs 'metrics'$"):
        load_results(_write(tmp_path / "old.json", json.dumps(bad)))


def test_the_schema_is_written_from_the_one_constant(fixture_path, monkeypatch):
    monkeypatch.setattr(results, "SCHEMA", 99)
    loaded = load_results(fixture_path)
    assert json.loads(dumps(loaded).splitlines()[0])["schema"] == 99
    assert json.loads(dumps(loaded.summary()).splitlines()[0])["schema"] == 99


def test_every_field_is_checked_and_in_one_shape():
    names = {f.name for f in fields(Record)}
    assert set(results._CHECKS) == names == set(SUMMARY_FIELDS) | set(DETAIL_FIELDS) | {"training"}
    assert not set(SUMMARY_FIELDS) & set(DETAIL_FIELDS)
    assert set(results._HEADER_CHECKS) == {f.name for f in fields(Header)}


def test_records_are_frozen_and_compare_by_value():
    r = Record.from_dict(_run_record())
    with pytest.raises(AttributeError):
        r.noise = "clean"
    assert replace(r, seed=1) != r and Record.from_dict(_run_record()) == r
    assert Results(Header(), [r]).records == (r,)


def test_check_reads_typed_baselines(tmp_path, capsys):
    base = tmp_path / "base.jsonl"
    assert main(["check", str(COMMITTED[0]), "--baseline", str(base), "--update"]) == 0
    assert base.read_bytes() == COMMITTED[0].read_bytes()  # a baseline of a baseline is itself
    assert main(["check", str(COMMITTED[0]), "--baseline", str(base), "--rtol", "0", "--atol", "0"]) == 0
    capsys.readouterr()
    bad = _write(tmp_path / "bad.jsonl", COMMITTED[0].read_text().replace('"noise":', '"noize":', 1))
    assert main(["check", str(bad), "--baseline", str(base)]) == 2
    assert f"{bad}:2: unknown record field 'noize'" in capsys.readouterr().err


def test_tables_refuse_records_without_per_clip_detail():
    from mocapbench import tables

    summary = load_results(COMMITTED[0])
    with pytest.raises(MocapbenchError, match="no per-clip detail"):
        tables.summarize(summary.records)


def test_the_gate_tells_apart_cross_noise_cells_that_differ_only_in_fit_noise(tmp_path):
    lines = FIXTURE.splitlines()
    cross = json.loads(lines[2])
    other = {**cross, "fit_noise": "swap@3", "metrics": {"mse": 9.0, "lag": -1}}
    path = _write(tmp_path / "two.jsonl", "\n".join(lines[:3] + [json.dumps(other)]) + "\n")
    base = gate.baseline_of(load_results(path))
    labels = sorted(r.identity[3] for r in base.records if r.protocol == "cross")
    assert labels == ["kalman <- paper", "kalman <- swap@3"]
    baseline = write_results(tmp_path / "base.jsonl", base)
    assert not gate.compare(load_results(path), load_results(baseline))[1]  # (rows, failed)
    worse = _write(tmp_path / "worse.jsonl", "\n".join(lines[:3] + [json.dumps({**other, "metrics": {"mse": 9.5, "lag": -1}})]) + "\n")
    rows, failed = gate.compare(load_results(worse), load_results(baseline))
    assert failed and [r[3] for r in rows if r[-1] == "worse"] == ["kalman <- swap@3"]
