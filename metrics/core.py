"""The metric registry, its calling convention, and the thesis's three metrics.

Every metric is a plain function ``f(y_true, y_pred, **needs) -> float`` on two arrays
(T, J, 3) in the benchmark representation (root row = displacement from the previous
frame, every other row relative to the root of the same frame). ``y_true`` comes first.

Calling convention. A metric is registered with metadata:

``better``
    ``"lower"``, ``"higher"``, ``"one"`` (closest to 1 is best) or ``"zero"`` (closest to 0,
    for signed values such as a lag).
``unit``
    the unit of the value (``"m^2"``, ``"mm"``, ...).
``needs``
    names of :class:`~mocapbench.datasets.skeleton.Skeleton` attributes the function takes as
    keyword arguments of the same name (``("parents", "root")``). :func:`score` passes
    ``getattr(skeleton, name)`` for each, so the runner never special-cases a metric.
``doc``
    a one-line description.

Outside packages add metrics with :func:`register_metric` in a module named by the
``mocapbench.metrics`` entry-point group.

The thesis (2020) defines ``mse`` (eq. 4), the bone-length error (eq. 5) and the joint-gradient
error (eq. 6). Where an equation and the prose around it disagree, we implement the prose;
each docstring below quotes the definition we implement.
"""

from __future__ import annotations

import math
from typing import Callable, Dict, Iterable, Optional, Sequence, Tuple

import numpy as np

from mocapbench.errors import InputError
from mocapbench.registry import Registry

METRICS: Registry = Registry("metric", entry_point_group="mocapbench.metrics", builtins="mocapbench.metrics")

BETTER = ("lower", "higher", "one", "zero")


def register_metric(name: str, *, better: str, unit: str, needs: Sequence[str] = (), doc: Optional[str] = None):
    """Decorator registering a metric function under ``name`` with its metadata.

    ``doc`` defaults to the first line of the function's docstring.
    """
    if better not in BETTER:
        raise ValueError(f"metric {name!r}: better must be one of {BETTER}, not {better!r}")

    def wrap(func: Callable) -> Callable:
        line = doc if doc is not None else ((func.__doc__ or "").strip().splitlines() or [""])[0]
        METRICS.register(name, func, better=better, unit=unit, needs=tuple(needs), doc=line)
        return func

    return wrap


def metric_info(name: str) -> Dict[str, object]:
    """``{"name", "better", "unit", "needs", "doc"}`` of a registered metric."""
    meta = METRICS.meta(name)
    return {
        "name": name,
        "better": meta.get("better", "lower"),
        "unit": meta.get("unit", ""),
        "needs": tuple(meta.get("needs", ())),
        "doc": meta.get("doc", ""),
    }


def badness(name: str, value: float) -> float:
    """``value`` of metric ``name`` as a loss (lower is better) by the metric's ``better``:
    itself for ``lower``, its negative for ``higher``, its distance from 1 for ``one``. The one
    place that reads a metric's direction."""
    better = metric_info(name)["better"]
    if better == "higher":
        return -float(value)
    if better == "one":
        return abs(float(value) - 1.0)
    if better == "zero":
        return abs(float(value))
    return float(value)


def _names(names: Optional[Iterable[str] | str]) -> list:
    if names is None:
        return METRICS.list()
    if isinstance(names, str):
        names = [names]
    out: list = []
    for n in names:
        if any(ch in n for ch in "*?["):
            hits = METRICS.list(n)
        else:
            METRICS.get(n)  # an unknown plain name raises, listing the known ones
            hits = [n]
        out.extend(h for h in hits if h not in out)
    return out


def score(y_true, y_pred, skeleton, names: Optional[Iterable[str] | str] = None) -> Dict[str, float]:
    """Every registered metric (or those ``names`` selects; wildcards allowed) as floats.

    Each metric receives the skeleton attributes its ``needs`` metadata lists.
    """
    y_true, y_pred = check_pair(y_true, y_pred)
    if y_true.shape[1] != skeleton.n_joints:
        raise InputError(f"arrays have {y_true.shape[1]} joints, the skeleton {skeleton.n_joints}")
    out: Dict[str, float] = {}
    for name in _names(names):
        func = METRICS.get(name)
        kwargs = {key: getattr(skeleton, key) for key in METRICS.meta(name).get("needs", ())}
        out[name] = float(func(y_true, y_pred, **kwargs))
    return out


def check_pair(y_true, y_pred) -> Tuple[np.ndarray, np.ndarray]:
    """Both arrays as float64 (T, J, 3) of one shape, or an InputError saying what is wrong."""
    a = np.asarray(y_true, dtype=np.float64)
    b = np.asarray(y_pred, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"y_true must have shape (T, J, 3), has {a.shape}")
    if b.shape != a.shape:
        raise InputError(f"y_pred has shape {b.shape}, y_true {a.shape}: they must match")
    if a.shape[0] == 0:
        raise InputError("no frames to score")
    return a, b


# -- the thesis's metrics -------------------------------------------------------------------
@register_metric("mse", better="lower", unit="m^2")
def mse(y_true, y_pred) -> float:
    """Squared error summed over all 3J coordinates (root displacement row included), mean over frames.

    Thesis eq. 4: ``mean_t sum_{j,c} (x_true[t,j,c] - x_pred[t,j,c])^2``. The root's row is
    its displacement from the previous frame, so a drifting root trajectory is penalised
    through its per-frame steps.
    """
    a, b = check_pair(y_true, y_pred)
    d = a - b
    return float(np.mean(np.einsum("tjc,tjc->t", d, d)))


def lengths(v: np.ndarray) -> np.ndarray:
    """Euclidean length of every 3-vector on the last axis: ``np.linalg.norm(v, axis=-1)``'s
    bits (it sums the three squares in this order), without its generic reduction, which
    costs several times more on a clip's (T, J, 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.sqrt(x * x + y * y + z * z)


def bone_vectors(x: np.ndarray, parents, root: Optional[int] = None) -> np.ndarray:
    """(T, B, 3) child minus parent for every bone (every joint with a parent, in index order).

    With ``root`` given the arrays are root-relative and the root's row is a displacement,
    so the root is taken at the origin: a bone from the root is just the child's row.
    """
    parents = np.asarray(parents, dtype=np.int64)
    if parents.shape != (x.shape[1],):
        raise InputError(f"parents has shape {parents.shape}, arrays have {x.shape[1]} joints")
    child = np.flatnonzero(parents >= 0)
    par = parents[child]
    out = x[:, child, :] - x[:, par, :]
    if root is not None:  # the root at the origin
        from_root, to_root = par == int(root), child == int(root)
        out[:, from_root] = x[:, child[from_root]]  # x - 0: the same values
        out[:, to_root] = -x[:, par[to_root]]
    return out


@register_metric("ble", better="lower", unit="m^2", needs=("parents", "root"))
def ble(y_true, y_pred, parents, root: Optional[int] = None) -> float:
    """Bone-length error: squared bone-length difference, mean over frames, summed over bones.

    Thesis eq. 5, as its text describes it: for every bone, the squared difference between
    the original and the predicted bone length, averaged over frames; the bone terms are
    summed. Where the printed equation and this prose disagree we follow the prose.

    ``parents`` gives each joint's parent (-1 for the root); a bone joins a joint to its
    parent. With ``root`` given the arrays are root-relative (the benchmark representation)
    and a bone from the root starts at the origin, since the root's row is a displacement,
    not a position. With ``root=None`` every row is taken as a position.
    """
    a, b = check_pair(y_true, y_pred)
    la = lengths(bone_vectors(a, parents, root))  # (T, B)
    lb = lengths(bone_vectors(b, parents, root))
    return float(np.sum(np.mean((la - lb) ** 2, axis=0)))


def joint_gradient(x: np.ndarray) -> np.ndarray:
    """(T-1,) g_t = sum over all coordinates of |x_t - x_{t-1}|, for t = 1 .. T-1."""
    return np.abs(np.diff(x, axis=0)).sum(axis=(1, 2))


@register_metric("grad", better="lower", unit="m")
def grad(y_true, y_pred) -> float:
    """Joint-gradient error: mean over frames t>=1 of |g_pred_t - g_true_t|, g_t = sum |x_t - x_{t-1}|.

    Thesis eq. 6: per frame the summed absolute change of every coordinate (all 3J, the root
    displacement row included), compared between prediction and truth. It measures
    smoothness: a jittery estimate has larger gradients, an over-smoothed one smaller.
    NaN for a clip of one frame (no gradient exists).
    """
    a, b = check_pair(y_true, y_pred)
    if a.shape[0] < 2:
        return math.nan
    return float(np.mean(np.abs(joint_gradient(b) - joint_gradient(a))))


@register_metric("grad_ratio", better="one", unit="1")
def grad_ratio(y_true, y_pred) -> float:
    """mean(g_pred) / mean(g_true) of the joint gradient: below 1 over-smoothed, above 1 jumpy.

    ``g`` as in :func:`grad`. NaN for one frame or when both are still, inf when only the
    truth is still.
    """
    a, b = check_pair(y_true, y_pred)
    if a.shape[0] < 2:
        return math.nan
    num, den = float(np.mean(joint_gradient(b))), float(np.mean(joint_gradient(a)))
    if den == 0.0:
        return math.nan if num == 0.0 else math.inf
    return num / den


__all__ = [
    "METRICS",
    "register_metric",
    "metric_info",
    "score",
    "check_pair",
    "mse",
    "ble",
    "bone_vectors",
    "grad",
    "grad_ratio",
    "joint_gradient",
]
