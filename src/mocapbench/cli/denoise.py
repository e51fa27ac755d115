"""``mocapbench denoise IN.bvh [IN2.bvh ... | DIR] --method NAME -o OUT.bvh|OUTDIR``: clean a
noisy capture into a BVH that opens in Blender or MotionBuilder.

The output has the input's skeleton, joint order, channel layout and frame rate; its
rotations are solved by bone-length-constrained IK from the method's denoised positions, the
twist about each bone taken from the input (see mocapbench/retarget.py). Joints treated as
missing (``--missing-zero``: at the world origin; the detector, on by default: broken bones)
are listed in a sidecar ``OUT.bvh.missing.json`` that ``mocapbench view`` draws in red.

Methods that learn from data are fitted on a data set's train/validation splits
(``--dataset``) or loaded from ``--checkpoint``; methods that learn nothing run with their
documented defaults unless ``--dataset`` is given to tune them. Outputs are written through a
temporary file and a rename; an existing one is replaced only with ``--force``, the input
never. With several inputs or a folder, ``-o`` is a folder: each file is reported, a bad file
is skipped, and the exit status is 1 if any failed; ``--jobs N`` denoises N files at a time in
worker processes (the method is fitted once, here, and sent to them), the summaries printed
in input order once all are done.

A capture has no ground truth, so the summary compares the output with the input
(mocapbench/diagnostics.py): how far the method moved each joint and the root, and how the
signs of noise changed (bone-length spread, velocity and acceleration outliers, jitter above
``--jitter-cutoff``). It warns when clean-looking stretches moved more than ``--clean-tol`` on
average or the root more than ``--root-tol``. ``--report REPORT.html`` (or ``.md``) writes
the per-joint table, and in HTML the per-joint plots, before and after.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

from mocapbench import denoise as dn
from mocapbench import diagnostics_report as report
from mocapbench import io as outio
from mocapbench.datasets import bvh as bvhfile
from mocapbench.diagnostics import CLEAN_TOL_MM, CUTOFF_HZ, ROOT_TOL_MM, diagnose
from mocapbench.errors import MocapbenchError
from mocapbench.executors import ProcessExecutor
from mocapbench.units import check_units, parse_units

from ._common import (MAX_WORKERS, WHY_WORKERS, add_data_option, add_param_option, apply_data_option, count,
                      parse_params, print_json, seed_type)

POSITION_FORMATS = (".npy", ".csv")
REPORT_FORMATS = (".html", ".md")


def _positions_for(spec: Optional[str], output: Path, multi: bool) -> Optional[Path]:
    """Where ``--positions`` goes: a path (one input), or a format (``npy``/``csv``) written
    next to each output BVH."""
    if not spec:
        return None
    fmt = spec if spec.startswith(".") else "." + spec
    if fmt.lower() in POSITION_FORMATS:
        return output.with_suffix(fmt.lower())
    if multi:
        raise MocapbenchError(f"with several inputs --positions takes a format (npy or csv), got {spec!r}")
    path = Path(spec)
    if path.suffix.lower() not in POSITION_FORMATS:
        raise MocapbenchError(f"--positions {spec} must end in .npy or .csv")
    return path


def _report_for(spec: Optional[str], output: Path, multi: bool) -> Optional[Path]:
    """Where ``--report`` goes: a path (one input), or a format (``html``/``md``) written next
    to each output BVH as ``OUT.report.html``."""
    if not spec:
        return None
    fmt = (spec if spec.startswith(".") else "." + spec).lower()
    if fmt in REPORT_FORMATS:
        return output.with_name(output.stem + ".report" + fmt)
    if multi:
        raise MocapbenchError(f"with several inputs --report takes a format (html or md), got {spec!r}")
    path = Path(spec)
    if path.suffix.lower() not in REPORT_FORMATS:
        raise MocapbenchError(f"--report {spec} must end in .html or .md")
    return path


def _diagnose(result, args) -> Dict[str, Any]:
    """:func:`mocapbench.diagnostics.diagnose` of the input against what is written, in metres."""
    cap = result.capture
    before = cap.world * cap.scale
    after = result.written * cap.scale  # the file as written, read back
    return diagnose(before, after, cap.skeleton.parents, cap.fps, cap.names, missing=result.masks["missing"],
                    cutoff_hz=args.jitter_cutoff, clean_tol_mm=args.clean_tol, root_tol_mm=args.root_tol)


def _report_text(path: Path, d: Dict[str, Any], summary: Dict[str, Any], result) -> str:
    meta = {"input": summary["input"], "output": summary["output"], "method": summary["method"]}
    if path.suffix.lower() == ".md":
        return report.markdown(d, meta)
    cap = result.capture
    return report.html_report(d, meta, cap.world * cap.scale, result.written * cap.scale, cap.names)


def _check_units(path: Path, units) -> None:
    """Refuse a unit name under which the capture's body is not a person's size; warn about
    such a number (:func:`mocapbench.units.check_units`)."""
    if units is None or path.suffix.lower() != ".bvh":
        return  # detected units, or a file the reader refuses with its own message
    sk = bvhfile.load_skeleton(path)
    note = check_units(sk, sk.offsets, units, where=str(path))
    if note:
        warnings.warn(note)


def format_summary(s: Dict[str, Any]) -> str:
    """The printed summary of one file, from :func:`mocapbench.denoise.denoise_file`'s dict
    (``--json`` prints the dict itself)."""
    m = s["missing"]
    params = ", ".join(f"{k}={v!r}" for k, v in s["params"].items()) or "defaults"
    lines = [
        f"{s['input']} -> {s['output']}",
        f"  method      {s['method']} ({params}); {s['fit']}",
    ]
    if s.get("fitted"):
        lines.append("  fitted      " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                                  for k, v in s["fitted"].items()))
    lines += [
        f"  clip        {s['frames']} frames at {s['fps']:g} fps, {s['joints']} body joints "
        f"({s['bvh_joints']} in the file), units {s['units']}",
        f"  missing     {m['total']['joint_frames']} joint-frames in {m['total']['frames']} frames "
        f"(at the origin: {m['zero']['joint_frames']} in {m['zero']['frames']} frames"
        + ("" if s["missing_zero"] else ", not checked") + f"; detected: {m['detected']['joint_frames']} in "
        f"{m['detected']['frames']} frames" + ("" if s["detect"] else ", detector off") + ")",
        f"  written     IK reconstruction error {s['reconstruction_mm']['mean']:.3g} mm mean, "
        f"{s['reconstruction_mm']['max']:.3g} mm max (file vs the method's positions)",
    ]
    extra = [p for p in (s.get("sidecar"), s.get("positions")) if p]
    if extra:
        lines.append("  also        " + ", ".join(extra))
    for note in s.get("notes", []):
        lines.append(f"  note        {note}")
    stages = s.get("seconds") or {}
    lines.append(f"  time        {s['wall_time_s']:.2f} s"
                 + (" (" + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()) + ")" if stages else ""))
    return "\n".join(lines)


def collect_inputs(inputs: Sequence[Union[str, os.PathLike]]) -> Tuple[List[Tuple[Path, Path]], bool]:
    """``[(file, name relative to its run), ...]`` and whether the run is a multi-file one
    (several inputs or a folder). A folder contributes every ``*.bvh`` below it."""
    out: List[Tuple[Path, Path]] = []
    multi = len(inputs) > 1
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            multi = True
            files = sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() == ".bvh")
            if not files:
                raise MocapbenchError(f"no .bvh files under {p}")
            out.extend((f, f.relative_to(p)) for f in files)
        else:
            out.append((p, Path(p.name)))
    names = [str(r) for _, r in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise MocapbenchError(f"several inputs would write the same output: {', '.join(dup)}")
    return out, multi


@dataclass(frozen=True)
class _Job:
    """One input and the output it becomes."""

    path: Path
    rel: Path
    target: Path


@dataclass(frozen=True)
class _Shared:
    """What every file's run shares (with ``--jobs``, sent to the worker with each file)."""

    args: argparse.Namespace
    method: Any
    shown: Dict[str, Any]
    fit: Any
    multi: bool
    protect: List[Path]
    options: Dict[str, Any]


def _denoise_one(job: _Job, shared: _Shared, capture=None) -> Dict[str, Any]:
    """Denoise one file: its summary, diagnostics included, or, with several inputs, an entry
    ``{"input", "output", "error"}`` for a file that failed (a single input raises)."""
    args, target = shared.args, job.target
    try:
        outio.ensure_dir(target.parent)
        positions = _positions_for(args.positions, target, shared.multi)
        report_path = _report_for(args.report, target, shared.multi)
        if report_path is not None and report_path.exists() and not args.force:
            raise MocapbenchError(f"{report_path} already exists; pass --force to replace it")
        if shared.multi:
            _check_units(job.path, args.units)
        kept: Dict[str, Any] = {}
        s = dn.denoise_file(job.path, target, shared.method, args.method, params=shared.shown, fit=shared.fit,
                            positions=positions, capture=capture, protect=shared.protect,
                            on_result=lambda r: kept.update(result=r), **shared.options)
        d = _diagnose(kept["result"], args)
        s["diagnostics"] = d
        if report_path is not None:
            outio.write_atomic(report_path, _report_text(report_path, d, s, kept["result"]), overwrite=args.force)
            s["report"] = str(report_path)
        return s
    except Exception as exc:  # noqa: BLE001 - a directory run carries on past a bad file
        if not shared.multi:
            raise
        message = str(exc) if isinstance(exc, MocapbenchError) else f"{type(exc).__name__}: {exc}"
        return {"input": str(job.path), "output": str(target), "error": message}


def _show(job: _Job, s: Dict[str, Any], args) -> None:
    """Print one file's outcome as the options ask (errors always, on stderr)."""
    if "error" in s:
        print(f"mocapbench denoise: {job.path}: error: {s['error']}", file=sys.stderr)
        return
    d = s["diagnostics"]
    if not args.json and not args.quiet:
        print("\n".join([format_summary(s)] + report.summary_lines(d)
                        + [f"  warning     {w}" for w in d["warnings"]]
                        + ([f"  report      {s['report']}"] if s.get("report") else [])))
    elif args.quiet:
        for w in d["warnings"]:
            print(f"mocapbench denoise: {job.path}: warning: {w}", file=sys.stderr)


def run(args) -> int:
    apply_data_option(args)
    params = parse_params(args.param)
    args.units = parse_units(args.units)
    inputs, multi = collect_inputs(args.inputs)
    if not multi:
        _check_units(inputs[0][0], args.units)  # before any fit
    out = Path(args.output)
    out_is_dir = multi or out.is_dir() or args.output.endswith(("/", "\\"))
    if not out_is_dir and out.suffix.lower() != ".bvh":
        raise MocapbenchError(f"-o {out} must end in .bvh (or name a folder)")
    if out_is_dir:
        if multi and (out.suffix.lower() == ".bvh" or (out.exists() and not out.is_dir())):
            raise MocapbenchError(f"with several inputs -o names a folder, got {out}")
        outio.ensure_dir(out)
    options = dict(units=args.units, missing_zero=args.missing_zero, detect=args.detect,
                   zero_tol=args.zero_tol, bone_tol=args.bone_tol, jump_tol=args.jump_tol, force=args.force)

    first = None
    if not multi and args.dataset is not None:  # check the skeleton before a long fit
        first = dn.load_capture(inputs[0][0], units=args.units)
    # A folder data set takes the capture's units (a registered one knows its own).
    ds_options = {"units": args.units} if args.dataset and args.units and Path(args.dataset).is_dir() else None
    if args.checkpoint:  # the checkpoint names its method when --method is left out
        from mocapbench.methods._checkpoint import resolve_checkpoint  # imports torch (the learned extra)

        args.method, params = resolve_checkpoint(args.checkpoint, args.method, params)
        params.pop("checkpoint")  # prepare_method passes it on
    elif not args.method:
        raise MocapbenchError("denoise needs --method NAME, or --checkpoint CKPT (which names its own)")
    method, fit = dn.prepare_method(args.method, params, dataset=args.dataset, checkpoint=args.checkpoint,
                                    noise=args.noise, seed=args.seed, dataset_options=ds_options,
                                    skeleton=first.skeleton if first is not None else None)
    shown = dict(params)
    if args.checkpoint:
        shown["checkpoint"] = args.checkpoint

    jobs = [_Job(path, rel, (out / rel).with_suffix(".bvh") if out_is_dir else out) for path, rel in inputs]
    shared = _Shared(args, method, shown, fit, multi, [q for q, _ in inputs], options)
    summaries: List[Dict[str, Any]] = []
    if multi and args.jobs > 1:
        with ProcessExecutor(min(args.jobs, len(jobs))) as ex:
            done = ex.map_progress(functools.partial(_denoise_one, shared=shared), jobs, desc="denoise",
                                   progress=not (args.quiet or args.json))
        for job, s in zip(jobs, done):
            _show(job, s, args)
            summaries.append(s)
    else:
        for job in jobs:
            s = _denoise_one(job, shared, capture=first if not multi else None)
            _show(job, s, args)
            summaries.append(s)
    failed = sum("error" in s for s in summaries)
    if args.json:
        print_json(summaries[0] if not multi else {"files": summaries, "failed": failed})
    elif multi and not args.quiet:
        print(f"{len(inputs) - failed} of {len(inputs)} files denoised" + (f", {failed} failed" if failed else ""))
    return 1 if failed else 0


def register(sub) -> None:
    p = sub.add_parser("denoise", help="clean a noisy BVH capture into a BVH (and a summary)",
                       description=__doc__.split("\n\n", 1)[1].replace("``", "") if __doc__ else None,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("inputs", nargs="+", metavar="IN", help="BVH files, or folders of them")
    p.add_argument("--method", "-m", default=None, help="a method name ('mocapbench list methods'); a+b chains "
                   "(default with --checkpoint: the method the checkpoint was trained as)")
    add_param_option(p)
    p.add_argument("--checkpoint", default=None, metavar="CKPT", help="a trained checkpoint (the method's "
                   "'checkpoint' parameter)")
    p.add_argument("--dataset", "-d", default=None, metavar="D",
                   help="fit the method on this data set's train/validation splits (a name or a folder of BVH)")
    add_data_option(p)
    p.add_argument("--noise", default="train-mix",
                   help="the noise model the tuner corrupts validation clips with (default: train-mix, "
                        "the blind protocol's mixture of every scenario and severity)")
    p.add_argument("--seed", type=seed_type(), default=0, help="seed of that noise (default: 0)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="OUT.bvh, or a folder (several inputs)")
    p.add_argument("--positions", default=None, metavar="OUT.npy|OUT.csv",
                   help="also write the denoised world positions (file units); with several inputs: npy or csv")
    p.add_argument("--missing-zero", action="store_true",
                   help="a joint at the world origin (0, 0, 0) in a frame is treated as unobserved")
    p.add_argument("--detect", action=argparse.BooleanOptionalAction, default=True,
                   help="mark joints of impossible frames (broken bones) unobserved before denoising (default: on)")
    p.add_argument("--bone-tol", type=float, default=0.04, metavar="M",
                   help="the detector's bone-length threshold in metres (default: 0.04)")
    p.add_argument("--jump-tol", type=float, default=0.04, metavar="M",
                   help="the detector's temporal threshold in metres (default: 0.04)")
    p.add_argument("--zero-tol", type=float, default=1e-6, metavar="M",
                   help="how close to the origin counts as 'at the origin', metres (default: 1e-6)")
    p.add_argument("--units", "--scale", default=None, metavar="U",
                   help="the file's units: m, cm, mm, in or metres per file unit (default: detected); "
                        "a unit under which the body is not a person's size is refused")
    p.add_argument("--report", default=None, metavar="REPORT.html|REPORT.md",
                   help="write a report on what the method changed (per joint, before and after; the HTML "
                        "has per-joint plots); with several inputs: html or md, next to each output")
    p.add_argument("--clean-tol", type=float, default=CLEAN_TOL_MM, metavar="MM",
                   help="warn when the motion of clean-looking stretches (below --jitter-cutoff) changed more "
                        "than this on average (default: %(default)s mm)")
    p.add_argument("--root-tol", type=float, default=ROOT_TOL_MM, metavar="MM",
                   help="warn when the root moved more than this (default: %(default)s mm)")
    p.add_argument("--jitter-cutoff", type=float, default=CUTOFF_HZ, metavar="HZ",
                   help="motion above this frequency counts as jitter in the summary (default: %(default)s Hz)")
    p.add_argument("--jobs", "-j", type=count(1, MAX_WORKERS, WHY_WORKERS), default=1, metavar="N",
                   help="with several inputs, denoise N files at a time in worker processes (default: 1)")
    p.add_argument("--force", action="store_true", help="replace existing outputs (never the input)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="print nothing on success but the diagnostics' warnings (on stderr)")
    p.set_defaults(func=run)
