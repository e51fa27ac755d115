"""Where a denoiser's time goes: exclusive wall time per stage of one call.

:func:`profile_call` runs a function once with the shared building blocks of the classical
methods wrapped in timers (:data:`STAGE_TARGETS`): the outlier detector
(``detector``), the gap fillers (``fill``) and the inverse-kinematics solver (``ik``);
everything else is the method's own numerics (``core``). Times are exclusive: a stage called
from inside another counts for itself only, so the stages and ``core`` add up to the total.
The wrappers are installed on the module attributes the methods look up and removed
afterwards, whatever happens.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import time
from contextlib import contextmanager
from typing import Callable, Dict, Iterator, List, Sequence, Tuple

#: (stage, module, attribute) of every function timed by default. The IK entry with attribute
#: ``"*"`` stands for every function defined in that module.
STAGE_TARGETS: Tuple[Tuple[str, str, str], ...] = (
    ("detector", "mocapbench.methods._robust", "detect_outliers"),
    ("detector", "mocapbench.methods.filters", "detect_outliers"),
    ("fill", "mocapbench.methods.filters", "fill_gaps"),
    ("fill", "mocapbench.methods.filters", "fill_hold"),
    ("fill", "mocapbench.methods.filters", "fill_smooth"),
    ("fill", "mocapbench.methods.filters", "fill_track"),
    ("fill", "mocapbench.methods.baselines", "fill_linear"),
    ("fill", "mocapbench.methods.ik", "fill_linear"),
    ("ik", "mocapbench.methods._ik_solver", "*"),
)


class StageTimer:
    """Accumulates exclusive time per stage of the functions :meth:`wrap` returns."""

    def __init__(self, clock: Callable[[], float] = time.perf_counter):
        self.clock = clock
        self.times: Dict[str, float] = {}
        self._children: List[float] = []  # per open call: time spent in timed callees

    def wrap(self, stage: str, fn: Callable) -> Callable:
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            start = self.clock()
            self._children.append(0.0)
            try:
                return fn(*args, **kwargs)
            finally:
                inner = self._children.pop()
                total = self.clock() - start
                self.times[stage] = self.times.get(stage, 0.0) + total - inner
                if self._children:
                    self._children[-1] += total

        timed.__wrapped_stage__ = stage
        return timed

    @contextmanager
    def installed(self, targets: Sequence[Tuple[str, object, str]]) -> Iterator[List[str]]:
        """Wrap ``module.attribute`` for every (stage, module, attribute) while inside; yields
        the dotted names actually wrapped (an attribute a module lacks is skipped)."""
        saved = []
        try:
            for stage, module, attr in targets:
                fn = getattr(module, attr, None)
                if fn is None or not callable(fn) or hasattr(fn, "__wrapped_stage__"):
                    continue
                saved.append((module, attr, fn))
                setattr(module, attr, self.wrap(stage, fn))
            yield [f"{m.__name__}.{a}" for m, a, _ in saved]
        finally:
            for module, attr, fn in reversed(saved):
                setattr(module, attr, fn)


def resolve_targets(targets=STAGE_TARGETS) -> List[Tuple[str, object, str]]:
    """(stage, module object, attribute) for ``targets`` given by module name; ``"*"``
    expands to every function the module defines. Modules that fail to import are skipped."""
    out = []
    for stage, name, attr in targets:
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        if attr == "*":
            out += [(stage, module, n) for n, f in vars(module).items()
                    if inspect.isfunction(f) and f.__module__ == module.__name__]
        else:
            out.append((stage, module, attr))
    return out


def profile_call(fn: Callable, *args, targets=STAGE_TARGETS, clock: Callable[[], float] = time.perf_counter,
                 **kwargs) -> Dict[str, object]:
    """Run ``fn(*args, **kwargs)`` once; returns ``{"result", "total", "stages", "wrapped"}``
    with ``stages`` the exclusive seconds of ``detector``, ``fill``, ``ik`` and ``core`` (the
    rest), every one present (0.0 when the stage never ran)."""
    timer = StageTimer(clock)
    with timer.installed(resolve_targets(targets)) as wrapped:
        start = clock()
        result = fn(*args, **kwargs)
        total = clock() - start
    stages = {s: timer.times.get(s, 0.0) for s in ("detector", "fill", "ik")}
    stages["core"] = total - sum(stages.values())
    return {"result": result, "total": total, "stages": stages, "wrapped": wrapped}
