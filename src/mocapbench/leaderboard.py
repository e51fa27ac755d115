"""Run registered methods over data sets, test conditions and seeds under two protocols; cache every step.

Protocols (the fair fight):

``blind`` (the headline)
    Every method, classical or learned, is tuned or trained **once** on a declared training
    noise (``training_noise``, by default ``train-mix``: each validation clip or training
    window drawn from every scenario and severity) and then scored on every test condition.
    No method learns which condition it is scored on.
``oracle``
    Each method is tuned again for each condition in ``oracle_noise``, on validation clips
    corrupted exactly as the test clips are: what knowing the noise is worth. Learned methods
    are trained once (blind) and reused here, since training per condition is out of budget;
    the table says so.

Test conditions are the listed ``noise`` specs (``paper``, ``clean``, ``gaps@3``) plus every
``scenario@level`` of ``scenarios`` x ``levels`` (see :mod:`mocapbench.noise.severity`).
``clean`` (severity 0) scores the harm a method does to good data. For ``cross_methods`` a
third set of cells (protocol ``cross``) scores each fit noise on each oracle condition: the
cross-noise figure, what a method tuned for one noise does under another.

A run has two phases, each a batch of independent jobs handed to an executor (local
processes by default, or a Dask cluster): first every (method, training split, fit noise) is
fitted and tuned once (:func:`mocapbench.tuning.tune`), then every (protocol, method, data
set, condition, seed) cell is scored on the test split. Both are cached
(:mod:`mocapbench.cache`), so a second run after adding one method runs only that method, and
an interrupted run picks up where it stopped.
"""

from __future__ import annotations

import inspect
import os
import platform
import sys
import time
from collections import OrderedDict
from importlib import metadata
from typing import Any, Dict, List, Literal, Optional, Sequence, Tuple

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from tqdm import tqdm

try:
    import tomllib
except ModuleNotFoundError:  # Python < 3.11
    import tomli as tomllib

from mocapbench.cache import Cache, _file_digest, method_modules, module_closure, source_fingerprint, stable_hash
from mocapbench.errors import MocapbenchError
from mocapbench.evaluation import fit_method, get_dataset, mean_over_clips, run_cell
from mocapbench.executors import make_executor
from mocapbench.methods import METHODS, create_method, list_methods
from mocapbench.noise import NOISE, base_name, corrupt
from mocapbench.noise.severity import LEVELS, SCENARIOS, conditions
from mocapbench.results import Header, Record, Results, label_of
from mocapbench.tuning import Budget

METRIC_MODULES = ["mocapbench.metrics", "mocapbench.evaluation", "mocapbench.tuning"]
#: the most seeds a run takes: each seed is a full pass over every condition
MAX_SEEDS = 1000


class BudgetConfig(BaseModel):
    """The tuner's budget, the same for every method (see :class:`mocapbench.tuning.Budget`)."""

    model_config = ConfigDict(extra="forbid", strict=True)
    rounds: int = Field(2, ge=1, le=20)
    candidates: int = Field(48, ge=1, le=10000)
    max_frames: int = Field(20000, ge=1, le=10_000_000)


class Reference(BaseModel):
    """The fixed method the headline score is normalised by (its parameters are never tuned)."""

    model_config = ConfigDict(extra="forbid", strict=True)
    method: str = "butterworth"
    params: Dict[str, Any] = Field(default_factory=lambda: {"cutoff": 6.0})


class Config(BaseModel):
    """What a leaderboard runs. Loaded from TOML (see bench/leaderboard.toml); every key is
    checked against this schema (types, bounds, unknown keys) with errors naming the key."""

    model_config = ConfigDict(extra="forbid", strict=True, validate_assignment=True)

    datasets: List[str] = Field(default_factory=lambda: ["synthetic"], min_length=1)
    noise: List[str] = Field(default_factory=lambda: ["paper"])
    scenarios: List[str] = Field(default_factory=list)
    levels: List[int] = Field(default_factory=lambda: list(LEVELS))
    protocols: List[Literal["blind", "oracle"]] = Field(default_factory=lambda: ["blind"], min_length=1)
    training_noise: str = "train-mix"
    oracle_noise: List[str] = Field(default_factory=list)  # default: every test condition but clean
    # Methods also scored with every fit noise (the training mix and each oracle condition) on
    # every oracle condition: the cross-noise figure (rows: training noise, columns: test noise).
    cross_methods: List[str] = Field(default_factory=list)
    methods: List[str] = Field(default_factory=lambda: ["*"], min_length=1)
    exclude: List[str] = Field(default_factory=list)
    seeds: int = Field(5, ge=1, le=MAX_SEEDS)
    baseline: str = "identity"
    reference: Reference = Field(default_factory=Reference)
    headline_metric: str = "wmpjpe"
    tune_metric: str = "mse"
    budget: BudgetConfig = Field(default_factory=BudgetConfig)
    train_dataset: Optional[str] = None
    limit: Optional[int] = Field(None, ge=1)  # test clips per data set (None = the whole split)
    fit_limit: Optional[int] = Field(None, ge=1)  # training and validation clips used to fit (None = all)
    params: Dict[str, Dict[str, Any]] = Field(default_factory=dict)
    dataset_options: Dict[str, Dict[str, Any]] = Field(default_factory=dict)
    plot_frames: List[float] = Field(default_factory=lambda: [0.25, 0.5, 0.75])  # fractions of the clip
    plot_methods: List[str] = Field(default_factory=list)  # default: the best three by the headline
    # The frames/s column: a timing pass of its own after scoring, one process, nothing else of
    # this run on the cores; each row's blind fit on the test clips of ``timing_condition``.
    timing: bool = True
    timing_condition: str = "paper"
    timing_repeats: int = Field(3, ge=1, le=50)
    timing_frames: int = Field(5000, ge=1, le=10_000_000)  # test frames timed per row (whole clips)
    # Table columns, in order; metrics not named here follow in registry order.
    columns: List[str] = Field(default_factory=lambda: ["wmpjpe", "mpjpe", "drift_max", "mse", "ble", "grad",
                                                        "accel", "lag", "peak_speed"])

    @field_validator("levels")
    @classmethod
    def _levels(cls, v):
        bad = [x for x in v if x not in LEVELS]
        if bad:
            raise ValueError(f"levels must be in {list(LEVELS)}, got {bad}")
        return v

    @field_validator("scenarios")
    @classmethod
    def _scenarios(cls, v):
        bad = [x for x in v if x not in SCENARIOS]
        if bad:
            raise ValueError(f"scenarios with severity levels are {list(SCENARIOS)}, got {bad}")
        return v

    @field_validator("plot_frames")
    @classmethod
    def _fractions(cls, v):
        if any(not 0.0 <= x <= 1.0 for x in v):
            raise ValueError("plot_frames are fractions of a clip, in [0, 1]")
        return v

    @classmethod
    def from_toml(cls, path) -> "Config":
        try:
            with open(path, "rb") as fh:
                raw = tomllib.load(fh)
        except OSError as exc:
            raise MocapbenchError(f"cannot read config {path}: {exc.strerror or exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise MocapbenchError(f"{path}: invalid TOML: {exc}") from None
        if not raw:
            raise MocapbenchError(f"{path}: the config is empty (expected a [leaderboard] table)")
        unknown = sorted(set(raw) - {"leaderboard"})
        if "leaderboard" in raw and unknown:
            raise MocapbenchError(f"{path}: unknown top-level tables {unknown} (only [leaderboard])")
        data = raw.get("leaderboard", raw)
        return cls.validated(data, source=str(path))

    @classmethod
    def validated(cls, data: Dict[str, Any], source: str = "config") -> "Config":
        try:
            return cls(**data)
        except ValidationError as exc:
            raise MocapbenchError(f"{source}: {_schema_message(exc)}") from None

    def test_conditions(self) -> List[str]:
        """Every condition the test clips are scored under, in table order."""
        out: List[str] = []
        for spec in list(self.noise) + conditions(self.scenarios, self.levels):
            if spec not in out:
                out.append(spec)
        return out

    def oracle_conditions(self) -> List[str]:
        tests = self.test_conditions()
        chosen = self.oracle_noise or [c for c in tests if base_name(c) != "clean"]
        missing = [c for c in chosen if c not in tests]
        if missing:
            raise MocapbenchError(f"oracle_noise {missing} are not test conditions of this run")
        return chosen

    def tuning_budget(self) -> Budget:
        return Budget(**self.budget.model_dump())

    def reference_label(self) -> str:
        return label_of(self.reference.method, self.reference.params)

    def method_names(self) -> List[str]:
        names: List[str] = [self.baseline]
        for pattern in self.methods:
            hits = [pattern] if "+" in pattern else list_methods(pattern)
            if not hits:
                raise MocapbenchError(f"no registered method matches {pattern!r}")
            names.extend(hits)
        excluded = set(list_methods(self.exclude)) if self.exclude else set()
        out: List[str] = []
        for n in names:
            if n not in out and n not in excluded:
                out.append(n)
        return out


def _schema_message(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(x) for x in err.get("loc", ())) or "(top level)"
        got = err.get("input")
        text = err.get("msg", "invalid")
        if err.get("type") == "extra_forbidden":
            text = "unknown key"
        parts.append(f"key {where!r}: {text}" + (f" (got {got!r})" if got is not None and err.get("type") != "missing" else ""))
    return "; ".join(parts)


# -- jobs (run in worker processes: plain functions on plain data) -----------------------
def _dataset(name: str, options: Dict[str, Any]):
    return get_dataset(name, options)



def fit_job(job: Dict[str, Any]) -> Dict[str, Any]:
    cache = Cache(job["cache"])
    if not cache.has_object("fits", job["key"]):
        train = _dataset(job["train_dataset"], job["train_options"])
        start = time.perf_counter()
        model = fit_method(job["method"], job["params"], train, job["noise"], seed=0, limit=job["fit_limit"],
                           metric=job["tune_metric"], budget=Budget(**job["budget"]))
        seconds = time.perf_counter() - start
        cache.put_object("fits", job["key"], model)
        cache.put_json("fits", job["key"], {"fit_seconds": seconds, "method": job["method"],
                                            "tuning": getattr(model, "tuning_", None)})
    return job


#: The test clips' noisy samples of the last conditions this process scored, by (data set,
#: options, limit, noise, seed): :func:`run` hands out the cells condition by condition, so
#: the rows of one condition share its noise instead of each drawing it again.
_SAMPLES: "OrderedDict[tuple, list]" = OrderedDict()
SAMPLES_KEPT = 2
#: Coordinates of a test split above which its samples are not kept (a second copy of a large
#: split per condition would cost more memory than its noise costs time): 256 MiB of them.
SAMPLES_MAX_VALUES = 1 << 25


def condition_samples(job: Dict[str, Any], clips: Sequence) -> list:
    """``corrupt(clip, job["noise"], job["seed"])`` of every clip of ``job``'s test split,
    kept for the next cells of the same condition (:data:`SAMPLES_KEPT` conditions, a split
    of up to :data:`SAMPLES_MAX_VALUES` coordinates)."""
    key = (job["dataset"], stable_hash(job["dataset_options"]), job["limit"], job["noise"], job["seed"])
    if key in _SAMPLES:
        _SAMPLES.move_to_end(key)
        return _SAMPLES[key]
    samples = [corrupt(clip, job["noise"], job["seed"]) for clip in clips]
    if sum(s.noisy.size for s in samples) > SAMPLES_MAX_VALUES:
        return samples
    _SAMPLES[key] = samples
    while len(_SAMPLES) > SAMPLES_KEPT:
        _SAMPLES.popitem(last=False)
    return samples


def cell_job(job: Dict[str, Any]) -> Dict[str, Any]:
    """Score one cell and cache its record (as JSON: :meth:`Record.to_dict`)."""
    cache = Cache(job["cache"])
    cached = cache.get_json("cells", job["key"])
    if cached is not None:
        return cached
    model = cache.get_object("fits", job["fit_key"])
    fit_meta = cache.get_json("fits", job["fit_key"]) or {}
    ds = _dataset(job["dataset"], job["dataset_options"])
    clips = ds.clips("test", limit=job["limit"])
    out = run_cell(model, clips, job["noise"], job["seed"], samples=condition_samples(job, clips))
    scenario, severity = condition_of(job["noise"])
    record = Record(
        protocol=job["protocol"], method=job["method"], label=job["label"], params=job["params"],
        dataset=job["dataset"], train_dataset=job["train_dataset"], noise=job["noise"],
        scenario=scenario, severity=severity, fit_noise=job["fit_noise"], seed=job["seed"],
        causal=bool(model.causal), fps=out.fps, frames=out.frames,
        fit_seconds=fit_meta.get("fit_seconds"), fit_key=job["fit_key"], tuned=_chosen(fit_meta.get("tuning")),
        metrics=mean_over_clips(out.clips), clips=out.clips, training=_training_info(model),
    ).to_dict()
    cache.put_json("cells", job["key"], record)
    return record


def condition_of(noise: str) -> Tuple[str, Optional[int]]:
    """(scenario, severity) of a test condition: ``gaps@3`` is ("gaps", 3), ``clean`` and any
    ``scenario@0`` are ("clean", 0), and a condition without a level (``paper``) has none."""
    _, _, level = noise.partition("@")
    scenario = base_name(noise) if level != "0" else "clean"
    severity = int(level) if level else (0 if base_name(noise) == "clean" else None)
    return scenario, severity


def _chosen(tuning: Optional[Dict[str, Any]]) -> Dict[str, Any]:
    """The tuned values of a fit, ``stage.param`` keys for chain stages after the first."""
    if not tuning:
        return {}
    out: Dict[str, Any] = {}
    for i, stage in enumerate(tuning.get("stages", [])):
        for k, v in (stage.get("chosen") or {}).items():
            out[f"{i}.{k}" if i else k] = v
    return out


def _training_info(model) -> Optional[Dict[str, Any]]:
    """What a learned model reports of its training budget; a chain reports its first learned stage."""
    for stage in getattr(model, "stages", [model]):
        info = stage.training_info()
        if info is not None:
            return info
    return None


# -- planning -------------------------------------------------------------------------
def _data_fingerprint(name: str, options: Dict[str, Any]) -> str:
    ds = _dataset(name, options)
    parts = ds.split()
    sizes = {n: ds.clip(n).n_frames for split in parts.values() for n in split}
    return stable_hash({"name": name, "options": options, "splits": parts, "frames": sizes})


def _entries(config: Config):
    """(label, method, params) of every row: the configured methods and the fixed reference."""
    out = [(m, m, dict(config.params.get(m, {}))) for m in config.method_names()]
    ref = config.reference
    if ref.method and not any(label == config.reference_label() for label, _, _ in out):
        out.append((config.reference_label(), ref.method, dict(ref.params)))
    return out


def plan(config: Config, cache_root: str):
    fits: Dict[str, Dict[str, Any]] = {}
    cells: List[Dict[str, Any]] = []
    tests = config.test_conditions()
    fit_noises = {config.training_noise} | (set(config.oracle_conditions()) if "oracle" in config.protocols else set())
    code_common = source_fingerprint(module_closure(METRIC_MODULES + ["mocapbench.noise"]
                                                    + _noise_modules(set(tests) | fit_noises)))
    data_fp = {}
    for name in set(config.datasets) | ({config.train_dataset} if config.train_dataset else set()):
        opts = config.dataset_options.get(name, {})
        data_fp[name] = _data_fingerprint(name, opts) + source_fingerprint(module_closure(_dataset_modules(name, opts)))
    budget = config.budget.model_dump()
    for label, method, params in _entries(config):
        code = source_fingerprint(method_modules(create_method(method, **params)))
        trainable = any(METHODS.meta(n).get("trainable") for n in method.split("+"))
        for dataset in config.datasets:
            train = config.train_dataset or dataset
            train_opts = config.dataset_options.get(train, {})
            # A learned method (or a fixed checkpoint) keeps its one training in every protocol.
            retunable = not trainable and "checkpoint" not in str(params)

            def fit_key_of(fit_noise: str) -> str:
                fit_noise = fit_noise if retunable else config.training_noise
                fit_key = stable_hash({"m": method, "p": _by_content(params), "train": data_fp[train],
                                       "noise": fit_noise, "code": code, "common": code_common,
                                       "fit_limit": config.fit_limit, "budget": budget,
                                       "metric": config.tune_metric})
                fits.setdefault(fit_key, {"key": fit_key, "cache": cache_root, "method": method,
                                          "params": params, "train_dataset": train,
                                          "train_options": train_opts, "noise": fit_noise,
                                          "fit_limit": config.fit_limit, "budget": budget,
                                          "tune_metric": config.tune_metric})
                return fit_key

            for protocol in config.protocols:
                for noise in (config.oracle_conditions() if protocol == "oracle" else tests):
                    fit_noise = noise if (protocol == "oracle" and retunable) else config.training_noise
                    fit_key = fit_key_of(fit_noise)
                    for seed in range(config.seeds):
                        cells.append(_cell(fit_key, data_fp[dataset], noise, seed, protocol, label, method,
                                           params, dataset, train, fit_noise, config, cache_root))
            if label in config.cross_methods and retunable:
                for fit_noise in [config.training_noise] + config.oracle_conditions():
                    fit_key = fit_key_of(fit_noise)
                    for noise in config.oracle_conditions():
                        for seed in range(config.seeds):
                            cells.append(_cell(fit_key, data_fp[dataset], noise, seed, "cross", label, method,
                                               params, dataset, train, fit_noise, config, cache_root))
    unknown = sorted(set(config.cross_methods) - {label for label, _, _ in _entries(config)})
    if unknown:
        raise MocapbenchError(f"cross_methods {unknown} are not rows of this run")
    return list(fits.values()), cells


def _cell(fit_key, data_fp, noise, seed, protocol, label, method, params, dataset, train, fit_noise, config,
          cache_root) -> Dict[str, Any]:
    key = stable_hash({"fit": fit_key, "data": data_fp, "noise": noise, "seed": seed, "limit": config.limit,
                       "protocol": protocol, "label": label})
    return {"key": key, "fit_key": fit_key, "cache": cache_root, "method": method, "label": label,
            "params": params, "dataset": dataset, "train_dataset": train, "protocol": protocol,
            "fit_noise": fit_noise, "dataset_options": config.dataset_options.get(dataset, {}),
            "noise": noise, "seed": seed, "limit": config.limit}


def _by_content(params: Dict[str, Any]) -> Dict[str, Any]:
    """``params`` with every checkpoint path (``checkpoint``, ``STAGE.checkpoint``) replaced by
    the file's content hash: a cached fit follows the model, not where its file lies."""
    return {k: (f"sha256:{_file_digest(v)}" if (k == "checkpoint" or k.endswith(".checkpoint")) and v else v)
            for k, v in params.items()}


def _noise_modules(names) -> List[str]:
    return sorted({inspect.getmodule(NOISE.get(base_name(n))).__name__ for n in names} | {"mocapbench.noise.severity"})


def _dataset_modules(name: str, options) -> List[str]:
    return [inspect.getmodule(type(_dataset(name, options))).__name__]


# -- running --------------------------------------------------------------------------
def run(config: Config, cache_root: str, executor: str = "process", workers: Optional[int] = None,
        scheduler: Optional[str] = None, progress: bool = True) -> Results:
    """Plan, fit and score (what the cache lacks), then time; the results with their records in
    :func:`record_order`."""
    fits, cells = plan(config, str(cache_root))
    cache = Cache(cache_root)
    todo_fits = [f for f in fits if not cache.has_object("fits", f["key"])]
    todo_cells = [c for c in cells if cache.get_json("cells", c["key"]) is None]
    # Condition by condition, so that a worker's next cells reuse its noisy samples (condition_samples).
    todo_cells.sort(key=lambda c: (c["dataset"], stable_hash(c["dataset_options"]), str(c["limit"]), c["noise"],
                                   c["seed"]))
    with make_executor(executor, workers=workers, scheduler=scheduler) as ex:
        ex.map_progress(fit_job, todo_fits, desc="fit", progress=progress)
        ex.map_progress(cell_job, todo_cells, desc="score", progress=progress)
    found = [cache.get_json("cells", c["key"]) for c in cells]
    missing = [c for c, r in zip(cells, found) if r is None]
    if missing:
        raise MocapbenchError(f"{len(missing)} cells did not complete (first: {missing[0]['method']})")
    records = sorted((Record.from_dict(r, where=f"cached cell {c['key']}") for c, r in zip(cells, found)),
                     key=record_order(config))
    timing = timing_pass(config, records, cache, progress=progress) if config.timing else {}
    header = Header(
        created=time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        machine=machine_info(),
        versions=package_versions(),
        config=config.model_dump(mode="json"),
        timing=timing,
        run={"fits": len(fits), "fits_run": len(todo_fits), "cells": len(cells), "cells_run": len(todo_cells)},
    )
    return Results(header, records)


def timing_pass(config: Config, records: List[Record], cache: Cache, progress: bool = False
                ) -> Dict[str, Any]:
    """Each row's denoising throughput, measured on its own: after all scoring, in this one
    process, one row at a time. The row's blind fit (from the cache) denoises whole test clips
    of ``timing_condition`` (up to ``timing_frames`` frames): one warm-up pass, then the median
    of ``timing_repeats`` timed passes. Returns ``{"how": ..., "rows": {dataset: {label: fps}}}``."""
    rows: Dict[str, Dict[str, float]] = {}
    chosen = {}
    for r in records:
        if r.protocol == "blind" and r.seed == 0:
            chosen.setdefault((r.dataset, r.label), r)
    begin = (time.perf_counter(), _busy_seconds(), _own_seconds())
    for (dataset, label), r in _progress(chosen.items(), progress, "time"):
        clips, frames = [], 0
        for clip in get_dataset(dataset, config.dataset_options.get(dataset, {})).clips("test", limit=config.limit):
            if frames >= config.timing_frames:
                break
            clips.append((clip, corrupt(clip, config.timing_condition, 0)))
            frames += clip.n_frames
        if not clips or not cache.has_object("fits", r.fit_key):
            continue
        model = cache.get_object("fits", r.fit_key)

        def one_pass() -> float:
            start = time.perf_counter()
            for clip, sample in clips:
                model.denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)
            return time.perf_counter() - start

        one_pass()  # warm-up: caches, lazy imports, thread pools
        seconds = sorted(one_pass() for _ in range(config.timing_repeats))[config.timing_repeats // 2]
        rows.setdefault(dataset, {})[label] = frames / seconds if seconds > 0 else float("inf")
    how = (f"median of {config.timing_repeats} passes after a warm-up, one process after all scoring, on up to "
           f"{config.timing_frames} test frames under {config.timing_condition} noise")
    out: Dict[str, Any] = {"how": how, "rows": rows}
    busy = _busy_seconds()
    if begin[1] is not None and busy is not None:
        # How busy the machine was apart from this pass, so a reader can tell an idle
        # measurement from a loaded one: all CPU time spent minus this process's own.
        wall = max(time.perf_counter() - begin[0], 1e-9)
        others = max(0.0, (busy - begin[1]) - (_own_seconds() - begin[2])) / wall
        cpus = os.cpu_count() or 1
        out["load"] = {"cpus": cpus, "others_busy": others, "seconds": wall}
        out["how"] = (f"{how}; other processes kept {others:.2f} of the {cpus} CPUs busy on average "
                      f"during the pass")
    return out


def _busy_seconds() -> Optional[float]:
    """CPU seconds every process has spent busy since boot (Linux's /proc/stat), or None."""
    try:
        with open("/proc/stat") as fh:
            fields = fh.readline().split()
        ticks = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
    except (OSError, ValueError):
        return None
    if not fields or fields[0] != "cpu" or len(ticks) < 5:
        return None
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")


def _own_seconds() -> float:
    """CPU seconds of this process, its threads and its waited-for children."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _progress(items, progress: bool, desc: str):
    items = list(items)
    if not progress:
        return items
    return tqdm(items, desc=desc, unit="row")


def record_order(config: Config):
    """Records in a stable, readable order (protocol, data set, condition, method, seed), so a
    diff of two runs' results shows which cells moved."""
    tests = config.test_conditions()
    protocols = list(config.protocols) + ["cross"]

    def key(r: Record):
        return (protocols.index(r.protocol), r.dataset, tests.index(r.noise), r.label, str(r.fit_noise), r.seed)

    return key


def machine_info() -> Dict[str, Any]:
    return {"platform": platform.platform(), "machine": platform.machine(),
            "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "python": sys.version.split()[0]}


def package_versions() -> Dict[str, str]:
    out = {}
    for pkg in ("mocapbench", "numpy", "scipy", "scikit-learn", "filterpy", "torch"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out
