"""The one interface every denoiser implements, and the registry that names them.

A method follows scikit-learn's estimator contract: every parameter is an ``__init__``
keyword stored unchanged under the same name; ``fit`` learns from training clips and
returns ``self``; ``denoise`` maps a noisy clip to its estimate::

    denoise(noisy (T, J, 3), mask (T, J) bool, skeleton, fps) -> (T, J, 3)

Arrays are in the benchmark representation (:mod:`mocapbench.datasets.skeleton`).
``mask`` is True where a joint is really observed; where it is False the noisy values carry
no information (they are zeros in the thesis's noise). ``causal = True`` promises that the
output at frame t depends on input frames <= t only (the conformance check tests it).
"""

from __future__ import annotations

import copy
import functools
import inspect
from typing import Any, Callable, ClassVar, Dict, List, Optional, Sequence

import numpy as np

from mocapbench.errors import InputError, ParameterError
from mocapbench.registry import Registry, RegistryError, did_you_mean

#: Built-ins: every public module of mocapbench.methods except the tooling (this module, the
#: conformance checks).
METHODS: Registry = Registry("method", entry_point_group="mocapbench.methods", builtins="mocapbench.methods",
                             exclude=("base", "conformance"))


class Method:
    """Base class of denoisers (see the module docstring for the contract).

    Tuning lives outside the method (:mod:`mocapbench.tuning`): a method declares
    ``search_space``, the candidate values of some of its own ``__init__`` parameters; a
    parameter left at ``None`` is "tune me", the one sentinel. ``param_defaults`` gives the
    value a ``None`` parameter takes when nothing tunes it (no validation clips, or denoise
    before any tuning). ``fit`` only learns from the clean training clips (a learned method
    trains there with the given noise); it never searches. Searched parameters must not change
    what ``fit`` learns, so the tuner fits once and scores every candidate on that fit.
    """

    causal: ClassVar[bool] = False
    #: True when ``denoise`` is meaningless before ``fit`` (the runner then always fits).
    needs_fit: ClassVar[bool] = False
    #: parameter -> candidate values the tuner tries (only for parameters left at None)
    search_space: ClassVar[Dict[str, Sequence[Any]]] = {}
    #: parameter -> the value a None parameter takes when nothing tunes it
    param_defaults: ClassVar[Dict[str, Any]] = {}
    #: True for learned methods whose ``fit`` trains a model (``train_model`` is theirs)
    trainable: ClassVar[bool] = False

    @classmethod
    def conformance_params(cls) -> Dict[str, Any]:
        """Parameters that make this method quick enough for the conformance checks."""
        return {}

    def training_info(self) -> Optional[Dict[str, Any]]:
        """What a learned model reports of its training budget (None for other methods)."""
        return None

    def resolved(self, name: str) -> Any:
        """A parameter's value, with ``None`` replaced by its entry in ``param_defaults``."""
        value = getattr(self, name)
        return self.param_defaults.get(name) if value is None else value

    def candidate_estimator(self, noisy: np.ndarray, mask: np.ndarray, skeleton, fps: float) -> Callable[[Dict[str, Any]], np.ndarray]:
        """For the tuner: a function of a candidate's parameters giving the estimate for this
        clip. A method may override it to do the work that no searched parameter changes once
        per clip (the fast path for scoring many candidates); the default copies the method,
        sets the candidate's parameters and denoises."""
        def estimate(params: Dict[str, Any]) -> np.ndarray:
            trial = copy.copy(self)
            trial.set_params(**params)
            return trial.denoise(noisy, mask, skeleton, fps)

        return estimate

    # -- scikit-learn style parameters -------------------------------------
    @classmethod
    def _param_names(cls) -> List[str]:
        sig = inspect.signature(cls.__init__)
        return [
            p.name
            for p in sig.parameters.values()
            if p.name != "self" and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        ]

    def get_params(self) -> Dict[str, Any]:
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> "Method":
        valid = set(self._param_names())
        for key, value in params.items():
            if key not in valid:
                raise ParameterError(f"{type(self).__name__} has no parameter {key!r}"
                                     f"{did_you_mean(key, valid)} (valid: {', '.join(sorted(valid))})")
            setattr(self, key, value)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    # -- the interface -------------------------------------------------------
    def fit(self, train: Sequence, validation: Sequence = (), *, noise: Any = "paper", seed: int = 0) -> "Method":
        """Learn from clean training clips (``Clip`` objects); tune on ``validation``.

        ``noise`` names the noise model (or is a model instance) the method will face, so a
        method may corrupt its training or validation clips with it; ``seed`` makes that
        reproducible. The default learns nothing.
        """
        return self

    def denoise(self, noisy: np.ndarray, mask: np.ndarray, skeleton, fps: float) -> np.ndarray:
        raise NotImplementedError

    # Some methods have more to return than positions (IK's rotations); they override this.
    def denoise_full(self, noisy, mask, skeleton, fps) -> Dict[str, Any]:
        return {"positions": self.denoise(noisy, mask, skeleton, fps)}


class FunctionMethod(Method):
    """Wraps a plain function ``f(noisy, mask, skeleton, fps, **params)`` as a method."""

    def __init__(self, func: Callable, causal: bool = False, **params: Any):
        self.func = func
        self.params = params
        self._causal = causal

    @property
    def causal(self) -> bool:  # type: ignore[override]
        return self._causal

    def get_params(self) -> Dict[str, Any]:
        return dict(self.params)

    def set_params(self, **params: Any) -> "Method":
        self.params.update(params)
        return self

    def __repr__(self) -> str:
        return f"{self.func.__name__}({', '.join(f'{k}={v!r}' for k, v in self.params.items())})"

    def denoise(self, noisy, mask, skeleton, fps):
        return self.func(noisy, mask, skeleton, fps, **self.params)


def check_frame(frame, mask, n_joints: int):
    """One frame of a stream as float64 (J, 3) and its (J,) bool mask, or an InputError: the
    shared input check of the methods' per-frame steppers."""
    x = np.asarray(frame, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    if x.shape != (n_joints, 3) or m.shape != (n_joints,):
        raise InputError(f"a frame must be ({n_joints}, 3) with a ({n_joints},) mask, got {x.shape} and {m.shape}")
    if not np.all(np.isfinite(x[m])):
        raise InputError("the frame has NaN or inf at joints the mask marks observed")
    return x, m


def register_method(name: str, *, causal: Optional[bool] = None, **defaults: Any):
    """Decorator registering a ``Method`` subclass or a plain denoising function.

    ``defaults`` are parameters bound for this name (``register_method("gru-1x512",
    layers=1, hidden=512)`` on one class gives one variant of a sweep).
    """

    def wrap(obj):
        if inspect.isclass(obj):
            if not issubclass(obj, Method):
                raise TypeError(f"{obj.__name__} must subclass mocapbench.methods.Method")
            factory = functools.partial(obj, **defaults) if defaults else obj
        else:
            factory = functools.partial(FunctionMethod, obj, bool(causal), **defaults)
        # Metadata comes from the configured instance (a class may compute ``causal`` from its
        # parameters); an explicit ``causal=`` must agree with it.
        instance = factory()
        is_causal = bool(instance.causal)
        if causal is not None and bool(causal) != is_causal:
            raise TypeError(f"method {name!r}: registered with causal={causal} but its instance says {is_causal}")
        METHODS.register(name, factory, causal=is_causal, defaults=dict(defaults),
                         trainable=bool(instance.trainable))
        return obj

    return wrap


def list_methods(pattern=None) -> List[str]:
    return METHODS.list(pattern)


def create_method(name: str, **params: Any) -> Method:
    """A method by name. ``a+b`` chains methods: ``b`` refines ``a``'s output.

    In a chain, ``stage.param`` keys (``ik.smooth=0.1``) go to one stage, plain keys to
    every stage that has that parameter.
    """
    if "+" in name:
        stages = name.split("+")
        methods = []
        for stage in stages:
            own = {k.split(".", 1)[1]: v for k, v in params.items() if k.startswith(stage + ".")}
            methods.append(create_method(stage, **own))
        plain = {k: v for k, v in params.items() if "." not in k}
        for key, value in plain.items():
            takers = [m for m in methods if key in m.get_params()]
            if not takers:
                known = sorted({k for m in methods for k in m.get_params()})
                raise ParameterError(f"no stage of {name!r} has a parameter {key!r}{did_you_mean(key, known)} "
                                     f"(valid: {', '.join(known)}; STAGE.PARAM sets one stage)")
            for m in takers:
                m.set_params(**{key: value})
        unknown = [k for k in params if "." in k and k.split(".", 1)[0] not in stages]
        if unknown:
            raise ParameterError(f"{name!r} has no stage for {unknown}")
        return Chain(methods, name=name)
    factory = METHODS.get(name)
    cls = getattr(factory, "func", factory)
    valid = None
    if cls is FunctionMethod and getattr(factory, "args", None):  # a plain function: its own keywords
        sig = inspect.signature(factory.args[0]).parameters.values()
        if not any(p.kind is p.VAR_KEYWORD for p in sig):
            valid = [p.name for p in sig if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)][4:]
    elif inspect.isclass(cls) and issubclass(cls, Method):
        valid = cls._param_names()
    if valid is not None:
        for key in params:
            if key not in valid:
                raise ParameterError(f"bad parameters for method {name!r}: no parameter {key!r}{did_you_mean(key, valid)} "
                                     f"(valid: {', '.join(valid) or 'none'}; see 'mocapbench describe {name}')")
    try:
        return factory(**params)
    except TypeError as exc:
        raise ParameterError(f"bad parameters for method {name!r}: {exc}") from None


class Chain(Method):
    """Methods applied one after another; causal only when every stage is."""

    def __init__(self, stages: Sequence[Method], name: str = ""):
        self.stages = list(stages)
        self.name = name

    @property
    def causal(self) -> bool:  # type: ignore[override]
        return all(s.causal for s in self.stages)

    @property
    def needs_fit(self) -> bool:  # type: ignore[override]
        return any(s.needs_fit for s in self.stages)

    def _stage_names(self) -> List[str]:
        return self.name.split("+") if self.name else [str(i) for i in range(len(self.stages))]

    def get_params(self) -> Dict[str, Any]:
        return {f"{n}.{k}": v for n, s in zip(self._stage_names(), self.stages) for k, v in s.get_params().items()}

    def set_params(self, **params: Any) -> "Method":
        """``stage.key`` keys (as :meth:`get_params` gives them) go to that stage."""
        stages = dict(zip(self._stage_names(), self.stages))
        for key, value in params.items():
            stage, _, inner = key.partition(".")
            if stage not in stages or not inner:
                raise ParameterError(f"chain {self.name!r} has no parameter {key!r} (use STAGE.PARAM)")
            stages[stage].set_params(**{inner: value})
        return self

    def fit(self, train, validation=(), *, noise="paper", seed=0):
        # Each stage is fitted on the clean data; later stages see earlier stages' output at
        # denoise time only, which keeps fitting independent of stage order.
        for s in self.stages:
            s.fit(train, validation, noise=noise, seed=seed)
        return self

    def denoise(self, noisy, mask, skeleton, fps):
        return self.denoise_full(noisy, mask, skeleton, fps)["positions"]

    def denoise_full(self, noisy, mask, skeleton, fps):
        out: Dict[str, Any] = {"positions": noisy}
        current = noisy
        for i, s in enumerate(self.stages):
            # After the first stage every joint has an estimate, so later stages see it all as observed.
            m = mask if i == 0 else np.ones_like(mask, dtype=bool)
            out = s.denoise_full(current, m, skeleton, fps)
            current = out["positions"]
        return out


def is_causal(name: str) -> bool:
    if "+" in name:
        return all(is_causal(n) for n in name.split("+"))
    return bool(METHODS.meta(name)["causal"])


__all__ = [
    "METHODS",
    "Method",
    "FunctionMethod",
    "Chain",
    "register_method",
    "create_method",
    "list_methods",
    "is_causal",
    "RegistryError",
]
