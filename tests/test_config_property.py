"""Config files under random content: a Config or a one-line MocapbenchError, never another exception."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocapbench.errors import MocapbenchError
from mocapbench.leaderboard import Config

KEYS = sorted(Config.model_fields) + ["method", "seed", "leaderboard", "x"]
SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True),
                    st.text(max_size=8))
VALUES = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                      st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                      max_leaves=6)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(KEYS), VALUES, max_size=5))
def test_random_configs_validate_or_fail_clearly(data):
    try:
        cfg = Config.validated(data, source="random.toml")
    except MocapbenchError as exc:
        text = str(exc)
        assert text.startswith("random.toml: ") and "\n" not in text
        return
    assert isinstance(cfg.seeds, int) and 1 <= cfg.seeds <= 1000
    assert all(isinstance(m, str) for m in cfg.methods)
