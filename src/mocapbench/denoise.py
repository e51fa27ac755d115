"""Denoise a user's capture: a noisy BVH in, a cleaned BVH (and a summary) out.

The pipeline behind ``mocapbench denoise``; each step lives in the module that owns its job:

1. :func:`~mocapbench.datasets.capture.load_capture` (:mod:`mocapbench.datasets.capture`):
   the file, its body, its skeleton and units, and the observed world positions.
2. :func:`~mocapbench.missing.missing_masks` (:mod:`mocapbench.missing`): what is treated
   as missing (at the origin, flagged by the detector) and the representation the method sees.
3. :func:`~mocapbench.evaluation.prepare_method` (:mod:`mocapbench.evaluation`, beside
   ``fit_method``): the method fitted on a data set, loaded from a checkpoint, or its defaults.
4. :func:`denoise_capture` (here): the method denoises the clip and
   :func:`~mocapbench.retarget.positions_to_bvh` (:mod:`mocapbench.retarget`) writes its
   positions onto the file's skeleton by IK.
5. :func:`denoise_file` (here): the outputs and the summary; the printed form and the input
   collection of the command are in :mod:`mocapbench.cli.denoise`.

Reconstruction tolerance (``reconstruction_mm`` of the summary: max and mean over body
joints and frames of the distance between the written file, loaded again, and the method's
denoised positions): where the method's output has the file's bone lengths (``ik``, chains
ending in ``ik``) the file reproduces it to the precision of the text (10 significant
digits); a method that changes bone lengths cannot be written exactly by a skeleton, and
the error is then the distance from its output to the skeleton's least-squares pose. Every
run measures and reports its own figures; those on the shared clips are measured by
``bench/test_bench_design.py::test_writer_reconstruction``.

Outputs are written all or nothing (:func:`mocapbench.io.write_all`): each through a
temporary file and a rename, so an output is complete or absent, and when one of a run's
outputs fails (an error, Ctrl-C) the new ones are removed and every replaced one restored.
An existing output is replaced only with ``force``, the input never.

The names of the steps above are re-exported here, so ``from mocapbench.denoise import
load_capture`` keeps working.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Union

import numpy as np

from mocapbench import io as outio
from mocapbench.arrays import csv_text, npy_bytes
from mocapbench.datasets import bvh as bvhfile
from mocapbench.datasets.capture import Capture, load_capture, reconstruction_error
from mocapbench.datasets.representation import to_world
from mocapbench.errors import InputError, MocapbenchError
from mocapbench.evaluation import body_topology_error, fitted_values, prepare_method
from mocapbench.missing import (
    DEFAULT_BONE_TOL, DEFAULT_JUMP_TOL, DEFAULT_ZERO_TOL, fill_root, frames_and_entries, missing_masks,
    observed_representation,
)
from mocapbench.retarget import WRITER_IK, positions_to_bvh, swing_towards
from mocapbench.viewer import sidecar_path

__all__ = [
    "Capture", "Denoised", "load_capture", "missing_masks", "fill_root", "observed_representation",
    "prepare_method", "denoise_capture", "positions_to_bvh", "reconstruction_error", "write_outputs",
    "sidecar_document", "denoise_file", "swing_towards", "positions_payload", "DEFAULT_ZERO_TOL",
    "DEFAULT_BONE_TOL", "DEFAULT_JUMP_TOL", "WRITER_IK",
]


# --------------------------------------------------------------------------------------
# One capture, end to end
# --------------------------------------------------------------------------------------
@dataclass(eq=False)
class Denoised:
    """The result of :func:`denoise_capture`: the ``bvh`` to write (and the file's bytes
    ``data``; ``text`` decodes them), the
    method's denoised world positions ``positions`` (T, J_body, 3, file units), the
    representation ``rep`` it returned, the ``masks`` of :func:`~mocapbench.missing.missing_masks` and the
    reconstruction ``error`` (mm) of the written text against ``positions``; ``seconds``: the
    wall time of each stage (``missing``, ``method``, ``rotations``, ``text``); ``written``:
    the body's world positions (T, J_body, 3, file units) as the written text reads back."""

    capture: Capture
    bvh: bvhfile.BVH
    data: bytes
    positions: np.ndarray
    rep: np.ndarray
    masks: Dict[str, Any]
    error: Dict[str, float]
    notes: List[str]
    seconds: Dict[str, float]
    written: np.ndarray

    @property
    def text(self) -> str:
        """The file to write, as text."""
        return self.data.decode("utf-8")


def denoise_capture(capture: Capture, method, *, missing_zero: bool = False, detect: bool = True,
                    zero_tol: float = DEFAULT_ZERO_TOL, bone_tol: float = DEFAULT_BONE_TOL,
                    jump_tol: float = DEFAULT_JUMP_TOL, digits: int = 10) -> Denoised:
    """Denoise a loaded capture with a prepared method and build the output file."""
    clock = _Stages()
    masks = missing_masks(capture, missing_zero=missing_zero, detect=detect, zero_tol=zero_tol,
                          bone_tol=bone_tol, jump_tol=jump_tol)
    clock.lap("missing")
    rep, mask, sk = masks["rep"], masks["mask"], capture.skeleton
    out = np.asarray(method.denoise(rep.copy(), mask.copy(), sk, capture.fps), dtype=np.float64)
    clock.lap("method")
    if out.shape != rep.shape:
        raise MocapbenchError(f"the method returned shape {out.shape}, expected {rep.shape}")
    if not np.all(np.isfinite(out)):
        raise MocapbenchError("the method returned NaN or inf")
    out[0, 0] = 0.0  # frame 0's displacement is zero by definition of the representation
    origin = fill_root(capture.world * capture.scale, ~masks["zero"][:, 0])[0, 0]
    positions = to_world(out, 0, origin) / capture.scale
    b, info = positions_to_bvh(capture.bvh, positions, sk, capture.offsets, capture.scale)
    clock.lap("rotations")
    data = bvhfile.dump_bytes(b, digits=digits)  # bytes throughout: a long take is not decoded and encoded again
    written = bvhfile.loads(data, path="<output>").positions()[:, capture.body]
    error = reconstruction_error(written, positions, capture.scale)
    clock.lap("text")
    notes = list(capture.notes) + list(masks["notes"]) + list(info["notes"])
    return Denoised(capture, b, data, positions, out, masks, error, notes, clock.seconds, written)


class _Stages:
    """Wall time per stage: ``lap(name)`` books the time since the previous lap."""

    def __init__(self) -> None:
        self.seconds: Dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - self._last
        self._last = now


def sidecar_document(result: Denoised) -> Dict[str, Any]:
    """The viewer's missing-joint sidecar (:mod:`mocapbench.viewer`): the body joints' names
    and every (frame, joint) treated as missing."""
    frames, joints = np.nonzero(result.masks["missing"])
    return {"joint_names": result.capture.names,
            "missing": [[int(f), int(j)] for f, j in zip(frames.tolist(), joints.tolist())]}


def positions_payload(result: Denoised, path: Path) -> Union[str, bytes]:
    """The ``--positions`` file: every BVH joint's world position (T, J, 3, file units),
    body joints as the method denoised them (before the IK onto the skeleton), joints above
    the body as the input has them; ``.npy`` or ``.csv`` (``joint_x, joint_y, ...``)."""
    b = result.capture.bvh
    world = b.positions()
    world[:, result.capture.body] = result.positions
    if path.suffix.lower() == ".npy":
        return npy_bytes(world)
    if path.suffix.lower() == ".csv":
        return csv_text(world, b.names)
    raise MocapbenchError(f"--positions {path} must end in .npy or .csv")


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.abspath(a) == os.path.abspath(b)


def write_outputs(files: Dict[Path, Union[str, bytes]], *, force: bool = False,
                  protect: Sequence[Path] = ()) -> List[Path]:
    """Write every ``{path: data}`` atomically; all or none (:func:`mocapbench.io.write_all`).
    Refuses a path among ``protect`` (the inputs) always and an existing one without
    ``force``, before writing anything; when a write fails (or is interrupted) every file
    replaced is restored and every new one removed."""
    paths = [Path(p) for p in files]
    for p in paths:
        for q in protect:
            if _same_file(p, Path(q)):
                raise MocapbenchError(f"{p} is an input; it is never overwritten")
        if p.exists() and not force:
            raise MocapbenchError(f"{p} already exists; pass --force to replace it")
    return outio.write_all({p: files[p] for p in paths}, overwrite=force)


def _missing_summary(masks: Dict[str, Any]) -> Dict[str, Any]:
    return {"zero": frames_and_entries(masks["zero"]),
            "detected": {**frames_and_entries(masks["detected"]),
                         "bone": int(masks["bone"].sum()), "temporal": int(masks["temporal"].sum())},
            "total": frames_and_entries(masks["missing"])}


def denoise_file(source, output, method, method_name: str, *, params: Optional[Dict[str, Any]] = None,
                 fit: Optional[Dict[str, Any]] = None, units=None, positions=None, missing_zero: bool = False,
                 detect: bool = True, zero_tol: float = DEFAULT_ZERO_TOL, bone_tol: float = DEFAULT_BONE_TOL,
                 jump_tol: float = DEFAULT_JUMP_TOL, force: bool = False, sidecar: bool = True,
                 capture: Optional[Capture] = None, protect: Sequence = (),
                 on_result: Optional[Callable[[Denoised], None]] = None) -> Dict[str, Any]:
    """Denoise one file into ``output`` (its sidecar ``OUTPUT.missing.json`` next to it, and
    ``positions`` if given) and return the summary (printed by :func:`mocapbench.cli.denoise.format_summary`). ``method``
    is prepared (:func:`mocapbench.evaluation.prepare_method`), ``fit`` the description it returned; ``capture``:
    ``source`` already loaded by :func:`~mocapbench.datasets.capture.load_capture`; ``protect``: more paths never to write
    (the other inputs of a run); ``on_result``: called with the :class:`Denoised` result
    before anything is written."""
    start = time.perf_counter()
    source, output = Path(source), Path(output)
    if output.suffix.lower() != ".bvh":
        raise MocapbenchError(f"output {output} must end in .bvh")
    planned = [output] + ([sidecar_path(output)] if sidecar else []) + ([Path(positions)] if positions else [])
    inputs = [source] + [Path(q) for q in protect]
    for p in planned:  # fail before the work, not after it
        if any(_same_file(p, q) for q in inputs):
            raise MocapbenchError(f"{p} is an input; it is never overwritten")
        if p.exists() and not force:
            raise MocapbenchError(f"{p} already exists; pass --force to replace it")
    read_start = time.perf_counter()
    if capture is None:
        capture = load_capture(source, units=units)
    read_s = time.perf_counter() - read_start
    data_skeleton = (fit or {}).get("skeleton")
    if data_skeleton is not None:
        err = body_topology_error(capture.skeleton, data_skeleton, (fit or {}).get("dataset", ""))
        if err:
            raise InputError(err, path=str(source))
    result = denoise_capture(capture, method, missing_zero=missing_zero, detect=detect, zero_tol=zero_tol,
                             bone_tol=bone_tol, jump_tol=jump_tol)
    if on_result is not None:
        on_result(result)
    files: Dict[Path, Union[str, bytes]] = {}
    if sidecar:
        files[sidecar_path(output)] = json.dumps(sidecar_document(result)) + "\n"
    if positions:
        files[Path(positions)] = positions_payload(result, Path(positions))
    files[output] = result.data  # last: the BVH appears once everything else is in place
    write_start = time.perf_counter()
    write_outputs(files, force=force, protect=inputs)
    # where the time went: a long capture's user sees what to change (the method, mostly)
    seconds = {"read": read_s, **result.seconds, "write": time.perf_counter() - write_start}
    return {
        "input": str(source),
        "output": str(output),
        "sidecar": str(sidecar_path(output)) if sidecar else None,
        "positions": str(positions) if positions else None,
        "method": method_name,
        "params": {k: v for k, v in (params or {}).items()},
        "fit": (fit or {}).get("text", ""),
        "fitted": fitted_values(method),
        "frames": capture.n_frames,
        "fps": capture.fps,
        "joints": len(capture.body),
        "bvh_joints": capture.bvh.skeleton.n_joints,
        "units": capture.units,
        "missing_zero": bool(missing_zero),
        "detect": bool(detect),
        "missing": _missing_summary(result.masks),
        "reconstruction_mm": result.error,
        "notes": result.notes,
        "wall_time_s": time.perf_counter() - start,
        "seconds": seconds,
    }
