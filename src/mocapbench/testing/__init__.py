"""Helpers for tests and examples, not used by the library: synthetic BVH files
(:mod:`~mocapbench.testing.bvh_samples`), noise written into BVH files
(:mod:`~mocapbench.testing.noisy_bvh`) and a plain-loop forward kinematics to check the fast
one against (:mod:`~mocapbench.testing.kinematics`) and the compiled kernels or a skip
(:mod:`~mocapbench.testing.kernels`)."""
