"""Plots: a log axis that starts near the data; zeros drawn on the edge of a log axis."""

import numpy as np

from mocapbench import plots
from mocapbench.plots import log_axis_start


def test_log_axis_starts_near_the_data_not_at_rounding_noise():
    means = np.array([0.674, 0.0111, 0.015, 1e-30])  # the noisy input, two methods, an exact one
    lows = means * 0.9
    left = log_axis_start(means, lows)
    assert left == 0.674 * 1e-6 / 2  # the exact method's 1e-30 does not stretch the axis
    assert log_axis_start(np.array([0.02, 0.03, 0.05]), np.array([0.01, 0.02, 0.04])) is None  # linear serves
    left = log_axis_start(np.array([10.0, 0.05]), np.array([9.0, 0.04]))
    assert left == 0.02  # half the smallest value shown (an interval's low end)


def test_a_zero_error_sits_on_the_robustness_panels_bottom_edge(tmp_path, monkeypatch):
    seen = {}
    save = plots._save

    def keep(fig, path):
        seen["fig"] = fig
        return save(fig, path)

    monkeypatch.setattr(plots, "_save", keep)
    heads = [{"label": "passes-through", "causal": True, "errors": {"clean": 0.0, "gaps@1": 0.5, "gaps@2": 4.0}},
             {"label": "smoother", "causal": False, "errors": {"clean": 2.0, "gaps@1": 3.0, "gaps@2": 6.0}}]
    out = plots.plot_robustness(heads, ["gaps"], [1, 2], "wmpjpe", "mm", tmp_path / "r.png")
    assert out.is_file()
    ax = seen["fig"].axes[0]
    assert ax.get_yscale() == "log"
    bottom = ax.get_ylim()[0]
    assert bottom == 0.5 / 1.5 / 1.2  # below the smallest positive value, the floor inside the panel
    through = [ln for ln in ax.get_lines() if ln.get_label() == "passes-through"][0]
    np.testing.assert_allclose(through.get_ydata(), [0.5 / 1.5, 0.5, 4.0])  # 0 drawn at the floor
    markers = [ln for ln in ax.get_lines() if ln.get_marker() == "v"]
    assert len(markers) == 1 and list(markers[0].get_xdata()) == [0]
    smoother = [ln for ln in ax.get_lines() if ln.get_label() == "smoother"][0]
    np.testing.assert_allclose(smoother.get_ydata(), [2.0, 3.0, 6.0])  # positive values as they are
