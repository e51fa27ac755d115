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

Where the code is. Three top-level folders of the repository install as subpackages
(``package-dir`` in pyproject.toml); everything else is under ``src/mocapbench/``::

    folder             imported as
    datasets/          mocapbench.datasets   BVH reading and writing, skeletons, the benchmark
                                             representation, forward kinematics, captures, data sets
    metrics/           mocapbench.metrics    the shared metrics and their registry
    methods/           mocapbench.methods    the denoisers, their registry, the conformance checks
    src/mocapbench/    mocapbench            the core modules, and:
      noise/           mocapbench.noise      the noise models and their registry
      cli/             mocapbench.cli        the ``mocapbench`` command, one module per subcommand
      testing/         mocapbench.testing    helpers for tests and benchmarks (sample BVH files,
                                             noise written into BVH files, a reference FK)

The layers, bottom first; a module imports only from its own layer or those below
(``tests/test_layout.py`` checks it):

1. base: ``errors``, ``io`` (atomic writes), ``arrays``, ``config``, ``registry``,
   ``validation``, ``hints``, ``executors``, ``datafetch``, ``compiled`` (loads the numba
   kernels of the layers above);
2. ``mocapbench.datasets``;
3. ``mocapbench.noise`` and ``mocapbench.metrics``;
4. ``mocapbench.methods``;
5. the pipeline: ``tuning`` (and ``methods.conformance``, which tunes), ``fitstate``,
   ``evaluation`` (fit, corrupt, denoise, score; ``prepare_method``), ``missing``,
   ``retarget`` (positions onto a BVH skeleton by IK), ``diagnostics``;
6. the applications: ``denoise``, ``live``, ``api``, ``units``, ``leaderboard``, ``tables``,
   ``headline``, ``results``, ``gate``, ``plots``, ``viewer``, ``describe`` and the rest;
7. ``mocapbench.cli``, which nothing in the library imports;
8. ``mocapbench.testing``, which only tests and benchmarks import.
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
