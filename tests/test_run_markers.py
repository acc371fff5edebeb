"""`run --markers`: a calibration log recorded from the simulated robot, then calibrate and run with it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import tdcr_planner as tp
from tdcr_planner.cli import main
from tdcr_planner.errors import InputError
from tdcr_planner.estimation.csvlog import marker_columns
from tdcr_planner.io.runlog import log_columns, read_run_log
from tdcr_planner.link.sim import SimLink
from tdcr_planner.pipeline import open_link

PLAN = Path(__file__).parent / "data" / "case3_plan_seed1.json"
S_MARKERS = np.array([25.0, 50.0, 75.0, 110.0, 135.0, 160.0])
ARCS = "25,50,75,110,135,160"


@pytest.mark.parametrize("plant", ["friction", "cosserat"])
def test_marker_columns_hold_the_plants_true_body(plant, tmp_path):
    plan = tp.Plan.load(PLAN)
    link = open_link("sim", plan, plant=plant)
    assert isinstance(link, SimLink)
    seen = []

    def check(k, row):  # called before the plant moves on: its body is the one this row logged
        m = np.array([row[c] for c in marker_columns(len(S_MARKERS))]).reshape(-1, 3)
        np.testing.assert_allclose(m, link.plant.backbone(S_MARKERS), rtol=0, atol=1e-9)
        seen.append(m)

    log = tmp_path / "calib.csv"
    tp.simulate(plan, refiner="none", link=link, log=log, callback=check,
                settings=tp.SimulationSettings(markers=S_MARKERS, max_cycles=12))
    header = log.read_text().splitlines()[0].split(",")
    K = plan.scene.n_obstacles
    # The run log's columns as before, in their order, then the markers.
    assert header == log_columns(K) + marker_columns(len(S_MARKERS))
    data = read_run_log(log)
    logged = np.stack([np.column_stack([data[f"m{k}_{a}"] for a in "xyz"]) for k in range(1, 7)], axis=1)
    run = data["cycle"] >= 0  # the rows of the pre-flight's settling window come first
    assert logged[run].shape == (12, 6, 3)
    np.testing.assert_allclose(logged[run], np.array(seen), rtol=0, atol=1e-6)
    # The plant's body it is: the tip marker is where the true body ends (L = 165 mm, marker at 160).
    assert np.all(np.linalg.norm(logged[:, -1] - np.column_stack(
        [data[f"true_tip_{a}"] for a in "xyz"]), axis=1) < 5.0 + 1e-6)


def test_without_markers_the_run_log_is_unchanged(tmp_path):
    plan = tp.Plan.load(PLAN)
    log = tmp_path / "run.csv"
    tp.simulate(plan, refiner="none", log=log, settings=tp.SimulationSettings(max_cycles=2))
    assert log.read_text().splitlines()[0].split(",") == log_columns(plan.scene.n_obstacles)


def test_run_markers_then_calibrate_then_run_and_estimate_with_the_model(tmp_path, capsys):
    calib, model = tmp_path / "calib.csv", tmp_path / "model.toml"
    assert main(["run", "--plan", str(PLAN), "--log", str(calib), "--markers", ARCS, "--refiner", "none",
                 "--hold", "0.2"]) == 0, capsys.readouterr()
    assert main(["calibrate", "--log", str(calib), "--marker-arc-lengths", ARCS, "--out", str(model)]) == 0
    err = capsys.readouterr().err
    assert "rows with markers, 6 markers" in err and "warning" not in err
    assert tp.load_shape_model(model).calibration["marker_arc_lengths_mm"] == S_MARKERS.tolist()
    code = main(["run", "--plan", str(PLAN), "--log", str(tmp_path / "run.csv"), "--shape-model", str(model),
                 "--seed", "1", "--hold", "0.2"])
    out = capsys.readouterr().out
    assert code == 0 and out.startswith("SAFE: refiner mpc"), out
    shapes = tmp_path / "shapes.csv"
    assert main(["estimate", "--log", str(calib), "--out", str(shapes), "--shape-model", str(model)]) == 0
    assert shapes.read_text().splitlines()[0].split(",")[3:6] == ["a1_1", "a2_1", "a3_1"]


@pytest.mark.parametrize("argv, message", [
    (["--markers", "30,abc"], "--markers: 'abc' is not a number"),
    (["--markers", "30,200"], "--markers: arc length 200 mm is outside the robot (0, 165] mm"),
    (["--markers", "0"], "--markers: arc length 0 mm is outside the robot (0, 165] mm"),
    (["--markers", "30,75,30"], "--markers: arc length 30 mm is given twice"),
    (["--markers", "30", "--link", "udp://127.0.0.1:9"],
     "--markers applies to --link sim, not udp://127.0.0.1:9: a real robot has no true body to record: its "
     "markers come from a motion-capture system, merged into the log"),
])
def test_bad_markers_are_one_line_with_exit_2_and_nothing_written(argv, message, tmp_path, capsys):
    log = tmp_path / "calib.csv"
    assert main(["run", "--plan", str(PLAN), "--log", str(log), *argv]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and message in err, err
    assert not log.exists()


def test_markers_without_a_log_are_refused(capsys):
    assert main(["run", "--plan", str(PLAN), "--markers", ARCS]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "--log" in err and "required" in err, err


class _RealRobot(SimLink):
    """A link without ground truth, as a real robot's."""

    def true_body(self, arc_lengths):
        return None


def test_simulate_refuses_markers_from_a_link_without_a_true_body(tmp_path):
    plan = tp.Plan.load(PLAN)
    with pytest.raises(InputError, match="markers need a simulated robot, not link 'udp://127.0.0.1:9'"):
        tp.simulate(plan, link="udp://127.0.0.1:9", log=tmp_path / "a.csv",
                    settings=tp.SimulationSettings(markers=S_MARKERS))
    link = _RealRobot(plan.robot, q_a0=plan.actuations[0])
    with pytest.raises(InputError, match="no true body; a real robot .* motion-capture system"):
        tp.simulate(plan, refiner="none", link=link, log=tmp_path / "b.csv",
                    settings=tp.SimulationSettings(markers=S_MARKERS))
    assert not (tmp_path / "b.csv").exists()
