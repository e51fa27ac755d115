"""mocapbench: classical and learned motion-capture denoisers on the same data, noise and metrics.

The verbs a notebook needs are attributes of the package, imported on first use so that
``import mocapbench`` stays light::

    import mocapbench as mb
    clip = mb.load_bvh("walk.bvh", units="cm")
    sample = mb.corrupt(clip, "jitter", seed=0)
    estimate = mb.create_method("butterworth").denoise(sample.noisy, sample.mask, clip.skeleton, clip.fps)
    print(mb.score(sample.clean, estimate, clip.skeleton, ["mpjpe"]))
    mb.save_bvh(clip, "walk.clean.bvh", positions=estimate)

``load_bvh``, ``save_bvh``: :mod:`mocapbench.api`; ``corrupt``: :func:`mocapbench.noise.corrupt`;
``create_method``: :func:`mocapbench.methods.create_method`; ``score``:
:func:`mocapbench.metrics.score`; ``evaluate``: :func:`mocapbench.evaluation.evaluate`.
"""

import importlib as _importlib

__version__ = "0.1.0"

#: public name -> (module, attribute), imported on first access.
_LAZY = {
    "load_bvh": ("mocapbench.api", "load_bvh"),
    "save_bvh": ("mocapbench.api", "save_bvh"),
    "corrupt": ("mocapbench.noise", "corrupt"),
    "create_method": ("mocapbench.methods", "create_method"),
    "score": ("mocapbench.metrics", "score"),
    "evaluate": ("mocapbench.evaluation", "evaluate"),
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name):
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'mocapbench' has no attribute {name!r}") from None
    value = getattr(_importlib.import_module(module), attr)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
