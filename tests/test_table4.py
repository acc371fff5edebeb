"""``reproduce table4`` in quick mode: files, metrics and the protocol's shapes."""

import json

import numpy as np

from tdcr_planner.experiments import get_table
from tdcr_planner.experiments.table4 import _metrics, measure
from tdcr_planner.model.robot import Robot


def test_quick_run_writes_table_json_and_figures(tmp_path):
    calls = []
    summary = get_table("table4")(tmp_path, None, True, lambda f, text: calls.append(f))
    for name in ("table4.md", "table4.json", "fig9.png", "fig10.png"):
        assert (tmp_path / name).stat().st_size > 0
    data = json.loads((tmp_path / "table4.json").read_text())
    assert data["format"] == "tdcr-table4" and data["configurations"] == 12
    assert np.array(data["ukf_errors_mm"]).shape == (12, 6)
    assert summary["paper"]["MAE_mm"] == 1.90
    assert summary["ukf"]["MAE_mm"] < summary["constant_curvature"]["MAE_mm"] / 2
    assert summary["ukf"]["MAE_mm"] == data["ukf"]["MAE_mm"]
    assert "constant-curvature" in summary["verdict"]
    assert calls[-1] == 1.0 and calls == sorted(calls)
    md = (tmp_path / "table4.md").read_text()
    assert "| MAE (mm) | 1.90 |" in md
    assert "12 configurations of the simulated friction robot (1 seed: 0)" in md
    assert "Quick mode (`--quick`): 12 configurations per seed (full: 43), 1 seed." in md
    assert md.count(summary["verdict"]) == 1


def test_protocol_is_deterministic_and_observes_six_points():
    robot = Robot.default()
    a, b = measure(robot, 2, seed=3), measure(robot, 2, seed=3)
    np.testing.assert_array_equal(a["ukf_errors"], b["ukf_errors"])
    assert a["true"].shape == (2, 6, 3) and a["dense_true"].shape == (2, 40, 3)
    # The last observation point is the tip; the true shapes start at segment 1's base.
    np.testing.assert_allclose(a["dense_true"][:, 0, :2], 0.0, atol=1e-12)
    assert a["cycles"] > 2 * 10


def test_metrics_definitions():
    errors = np.array([[1.0, 3.0], [2.0, 2.0]])
    m = _metrics(errors, 100.0)
    assert m["MinE_mm"] == 2.0 and m["MaxE_mm"] == 2.0 and m["MAE_mm"] == 2.0
    assert m["RMSE_mm"] == np.sqrt(18 / 4)
    assert m["RMSE_percent"] == 100 * np.sqrt(18 / 4) / 100.0
