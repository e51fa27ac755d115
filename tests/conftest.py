"""Shared fixtures. Real data is reached only through MOCAPBENCH_DATA (CI sets it)."""

import os
from pathlib import Path

import pytest
from hypothesis import settings

from mocapbench.config import DATA_ENV, data_dir

# Property tests draw new examples on every run where one develops (so they keep finding
# bugs), and the same examples in CI (so a red CI names a change, not a lucky draw):
# .ci/run sets HYPOTHESIS_PROFILE=ci.
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

BANDAI = "bandai-namco-1"


@pytest.fixture(scope="module")
def one_torch_thread():
    """torch on one thread for a module of tiny networks (they run faster so, and several
    times faster on a loaded machine); the setting is restored after it. Modules take it
    with ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    torch = pytest.importorskip("torch", reason="the learned methods need the 'learned' extra")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def data_root() -> Path:
    root = data_dir()
    if root is None:
        pytest.skip(f"real data not configured: set {DATA_ENV} to the data folder")
    if not root.is_dir():
        pytest.skip(f"{DATA_ENV}={root} is not a directory")
    return root


@pytest.fixture(scope="session")
def bandai_files(data_root) -> list:
    folder = data_root / BANDAI / "data"
    files = sorted(folder.glob("*.bvh"))
    if not files:
        pytest.skip(f"no {BANDAI} BVH files under {folder}")
    return files
