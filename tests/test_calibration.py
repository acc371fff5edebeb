"""Calibrated shape estimation: cubic-bending model, `calibrate`, model.toml, `--shape-model`, held out."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from control_plans import CASE1_TIGHT_VIA, via_plan
from tdcr_planner import Robot
from tdcr_planner.cli import main
from tdcr_planner.errors import ConfigError, InputError
from tdcr_planner.estimation.calibrated_model import (
    ROBOT_STATES,
    CalibratedEstimator,
    ShapeModel,
    actuation_features,
    make_estimator,
    polynomial_features,
)
from tdcr_planner.estimation.calibration import (
    CalibrationLog,
    fit_shape_model,
    fit_shape_parameters,
    parse_arc_lengths,
    read_calibration_log,
)
from tdcr_planner.estimation.csvlog import LOG_COLUMNS, write_experiment_log
from tdcr_planner.estimation.cubic_model import N_PARAMETERS, cubic_frames
from tdcr_planner.estimation.shape_model import shape_frames
from tdcr_planner.estimation.ukf import ShapeEstimator
from tdcr_planner.experiments.table4 import (
    CALIBRATION_SEED,
    calibrate_on_run,
    measure,
    record_calibration_log,
    run_id,
)
from tdcr_planner.io.runlog import read_run_log

S_MARKERS = np.array([30.0, 75.0, 120.0, 160.0])


def _random_actuation(robot: Robot, rng: np.random.Generator, n: int) -> np.ndarray:
    th = rng.uniform(0.05, 0.9, (n, 2)) * robot.bend_max
    ph = rng.uniform(-np.pi, np.pi, (n, 2))
    q = np.column_stack([th[:, 0], ph[:, 0], th[:, 1], ph[:, 1], rng.uniform(robot.z_min, robot.z_max, n)])
    return robot.clip_actuation(robot.to_actuation(q))


def test_cubic_model_is_constant_curvature_at_zero_and_the_paper_model_as_a_special_case(robot):
    s = np.linspace(0.0, robot.total_length, 13)
    q_a = robot.to_actuation(np.array([0.8, 1.0, 0.6, -2.0, 20.0]))
    pts, _ = cubic_frames(robot, q_a, np.zeros(12), s)
    np.testing.assert_allclose(pts[0], robot.body_points(robot.to_configuration(q_a), s), atol=1e-9)
    # eta_k enters as a2 = eta / 2 (eq. 24); with sigma = 0 the two models are the same body.
    beta = np.zeros(12)
    beta[1], beta[7] = 0.15, -0.2
    p_paper, R_paper = shape_frames(robot, q_a, [0.3, 0.0, -0.4, 0.0], s)
    p_cubic, R_cubic = cubic_frames(robot, q_a, beta, s)
    np.testing.assert_allclose(p_cubic[0], p_paper, atol=1e-9)
    np.testing.assert_allclose(R_cubic[0], R_paper, atol=1e-12)


def _synthetic_log(robot: Robot, n: int, seed: int, noise: float,
                   prior_seed: int = 3) -> tuple[CalibrationLog, np.ndarray]:
    """A calibration log of a robot whose body follows a known linear prior (drawn from ``prior_seed``)
    exactly, at n actuations drawn from ``seed``; and the true beta (n, 12)."""
    rng, prior_rng = np.random.default_rng(seed), np.random.default_rng(prior_seed)
    W, b0 = prior_rng.normal(0.0, 0.08, (6, 12)), prior_rng.normal(0.0, 0.02, 12)
    enc = _random_actuation(robot, rng, n)
    beta = actuation_features(robot, enc) @ W + b0
    pts, R = cubic_frames(robot, enc, beta, np.append(S_MARKERS, robot.total_length))
    markers = pts[:, :-1] + noise * rng.standard_normal(pts[:, :-1].shape)
    tips = np.concatenate([pts[:, -1], R[:, :, 2]], axis=1)
    markers[rng.random((n, len(S_MARKERS))) < 0.1] = np.nan  # occluded now and then
    return CalibrationLog(np.arange(n), 0.04 * np.arange(n), enc, tips, markers, S_MARKERS, []), beta


def test_calibration_recovers_a_synthetic_prior(robot, monkeypatch):
    # Ten markers and a weak fit ridge: every parameter is seen, so none is biased toward 0.
    monkeypatch.setattr(__import__(__name__), "S_MARKERS", np.linspace(16.5, 165.0, 10))
    log, _ = _synthetic_log(robot, 300, seed=3, noise=0.01)
    model = fit_shape_model(robot, log, fit_ridge=0.01)
    assert model.degree == 1  # the prior is linear: cross-validation finds it
    # On actuations it was not fitted on, the prior gives the true parameters and the true body.
    fresh, beta = _synthetic_log(robot, 50, seed=4, noise=0.0)
    pred = model.prior(robot, fresh.encoders)
    np.testing.assert_allclose(pred, beta, atol=0.02)
    s = np.linspace(0.0, robot.total_length, 12)
    err = np.linalg.norm(cubic_frames(robot, fresh.encoders, pred, s)[0]
                         - cubic_frames(robot, fresh.encoders, beta, s)[0], axis=-1)
    assert err.max() < 0.1
    assert model.calibration["marker_fit_rmse_mm"] < 0.05
    # With the default ridge and four markers, the body is still recovered, the parameters less so.
    log, _ = _synthetic_log(robot, 300, seed=3, noise=0.01)
    pred = fit_shape_model(robot, log).prior(robot, fresh.encoders)
    err = np.linalg.norm(cubic_frames(robot, fresh.encoders, pred, s)[0]
                         - cubic_frames(robot, fresh.encoders, beta, s)[0], axis=-1)
    assert err.mean() < 0.2


def test_model_toml_round_trip_is_exact_and_bad_files_name_the_key(robot, tmp_path):
    log, _ = _synthetic_log(robot, 80, seed=5, noise=0.05)
    model = fit_shape_model(robot, log, runs=["bench/seed=1"])
    path = tmp_path / "model.toml"
    path.write_text(model.to_toml())
    back = ShapeModel.from_toml(path)
    q = _random_actuation(robot, np.random.default_rng(0), 5)
    np.testing.assert_array_equal(back.prior(robot, q), model.prior(robot, q))
    np.testing.assert_array_equal(back.Q, model.Q)
    assert back.calibration_runs == ("bench/seed=1",)
    path.write_text(model.to_toml().replace("decay = ", "decay_typo = "))
    with pytest.raises(ConfigError, match=r"\[ukf\]: missing key 'decay'"):
        ShapeModel.from_toml(path)
    path.write_text(model.to_toml().replace('format = "tdcr-shape-model"', 'format = "tdcr-robot"'))
    with pytest.raises(ConfigError, match="format must be 'tdcr-shape-model'"):
        ShapeModel.from_toml(path)


def test_polynomial_features_are_all_monomials():
    x = np.array([[2.0, 3.0]])
    np.testing.assert_array_equal(polynomial_features(x, 2), [[2.0, 3.0, 4.0, 6.0, 9.0]])


def _write_log(path, robot, n=40, markers=S_MARKERS, seed=0):
    rng = np.random.default_rng(seed)
    enc = _random_actuation(robot, rng, n)
    pts, R = cubic_frames(robot, enc, np.zeros(12), np.append(markers, robot.total_length))
    tips = np.concatenate([pts[:, -1], R[:, :, 2]], axis=1)
    write_experiment_log(path, 0.04 * np.arange(n), enc, tips, pts[:, :-1])
    return path


def test_written_log_reads_back_with_unseen_markers(robot, tmp_path):
    path = _write_log(tmp_path / "c.csv", robot)
    lines = path.read_text().splitlines()
    cells = lines[3].split(",")
    cells[len(LOG_COLUMNS) + 3:len(LOG_COLUMNS) + 6] = ["", "", ""]  # marker 2 not seen on line 4
    lines[3] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    log = read_calibration_log(path, robot, S_MARKERS)
    assert log.markers.shape == (40, 4, 3)
    assert np.isnan(log.markers[2, 1]).all() and np.isfinite(log.markers[2, [0, 2, 3]]).all()
    assert log.lines[2] == 4


def _edit(path, column, line, value):
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[line - 1].split(",")
    cells[header.index(column)] = value
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def _drop_column(path, column):
    lines = [ln.split(",") for ln in path.read_text().splitlines()]
    j = lines[0].index(column)
    path.write_text("\n".join(",".join(c[:j] + c[j + 1:]) for c in lines) + "\n")


@pytest.mark.parametrize("damage, arcs, message", [
    (lambda p: _drop_column(p, "m2_y"), "30,75,120,160", "missing marker column m2_y"),
    (lambda p: None, "30,75,120", "column m4_x: the log has marker columns for marker 4 but "
                                  "--marker-arc-lengths gives 3 arc length(s)"),
    (lambda p: None, "30,75,120,160,164", "missing marker column m5_x"),
    (lambda p: _edit(p, "m3_z", 5, "abc"), "30,75,120,160", "line 5: m3_z = 'abc' is not a finite number"),
    (lambda p: _edit(p, "m1_y", 7, ""), "30,75,120,160",
     "line 7: m1_y is empty but not the rest of its marker"),
    (lambda p: [_edit(p, f"m2_{a}", line, "") for line in range(2, 42) for a in "xyz"], "30,75,120,160",
     "marker 2 (column m2_x, s = 75 mm) is never seen"),
    (lambda p: _drop_column(p, "tip_y"), "30,75,120,160", "missing column(s) tip_y"),
])
def test_bad_calibration_logs_are_refused_naming_the_column(robot, tmp_path, capsys, damage, arcs, message):
    path = _write_log(tmp_path / "c.csv", robot)
    damage(path)
    code = main(["calibrate", "--log", str(path), "--marker-arc-lengths", arcs,
                 "--out", str(tmp_path / "m.toml")])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "m.toml").exists()


@pytest.mark.parametrize("arcs, message", [
    ("30,abc", "--marker-arc-lengths: 'abc' is not a number"),
    ("30,200", "--marker-arc-lengths: arc length 200 mm is outside the robot (0, 165] mm"),
    ("0,30", "--marker-arc-lengths: arc length 0 mm is outside the robot"),
    ("30,75,30", "--marker-arc-lengths: arc length 30 mm is given twice"),
])
def test_arc_lengths_outside_the_robot_are_refused(robot, arcs, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace("]", r"\]")):
        parse_arc_lengths(arcs, robot)


def test_calibrate_then_estimate_with_the_model(robot, tmp_path, capsys):
    calib, _ = record_calibration_log(robot, tmp_path / "calib.csv", S_MARKERS, 3, seed=CALIBRATION_SEED)
    evaluation, _ = record_calibration_log(robot, tmp_path / "eval.csv", S_MARKERS, 1, seed=1)
    model = tmp_path / "model.toml"
    code = main(["calibrate", "--log", str(calib), "--marker-arc-lengths", "30,75,120,160",
                 "--out", str(model)])
    assert code == 0, capsys.readouterr().err
    assert "rows with markers, 4 markers" in capsys.readouterr().err
    out = tmp_path / "shapes.csv"
    assert main(["estimate", "--log", str(evaluation), "--out", str(out), "--shape-model", str(model)]) == 0
    header = out.read_text().splitlines()[0].split(",")
    assert header[3:6] == ["a1_1", "a2_1", "a3_1"] and "p6_z" in header
    # The paper's model, named or by default: today's output, byte for byte.
    paper, default = tmp_path / "paper.csv", tmp_path / "default.csv"
    assert main(["estimate", "--log", str(evaluation), "--out", str(paper), "--shape-model", "paper"]) == 0
    assert main(["estimate", "--log", str(evaluation), "--out", str(default)]) == 0
    assert paper.read_bytes() == default.read_bytes()
    assert default.read_text().splitlines()[0].split(",")[3:7] == ["eta1", "sigma1", "eta2", "sigma2"]
    assert main(["estimate", "--log", str(evaluation), "--out", str(paper), "--shape-model",
                 str(tmp_path / "none.toml")]) == 2
    assert "none.toml: file not found" in capsys.readouterr().err


def test_held_out_evaluation_refuses_the_calibration_run(robot):
    model = calibrate_on_run(robot, 2, seed=7)
    assert model.calibration_runs == (run_id(robot, 7),)
    with pytest.raises(InputError, match="calibrated on"):
        measure(robot, 1, seed=7, shape_model=model)
    data = measure(robot, 1, seed=8, shape_model=model)  # another run: evaluated
    assert data["cal_errors"].shape == (1, 6)
    # The paper's UKF beside it sees the same run as without it: its results are today's.
    np.testing.assert_array_equal(data["ukf_errors"], measure(robot, 1, seed=8)["ukf_errors"])
    # Another parameter set with the calibration's seed is another run too.
    other = Robot(plant={"model": "friction", "joint_stiffness": 35.0}, source="<other>")
    assert run_id(other, 7) != run_id(robot, 7)


def test_paper_shape_model_is_the_paper_estimator(robot):
    assert type(make_estimator(robot, "paper")) is ShapeEstimator
    assert type(make_estimator(robot)) is ShapeEstimator


def test_calibrated_estimators_robot_states_are_the_stated_shape_changes(robot):
    log, _ = _synthetic_log(robot, 40, seed=6, noise=0.05)
    est = CalibratedEstimator(robot, fit_shape_model(robot, log))
    config = np.array([0.8, 0.3, 0.5, -1.2, 20.0])
    prior = est.model.shape_model.prior_of_configuration(config)
    h = np.zeros((len(ROBOT_STATES), est.dim_x))
    h[:, N_PARAMETERS:] = 0.2 * np.eye(len(ROBOT_STATES))  # one robot state at a time
    delta = est.model._parameters(config, prior, h) - prior
    in1, out1, in2, out2 = (delta[:, k:k + 3] for k in (0, 3, 6, 9))
    gain1, gain2, profile1, twist1, twist2 = range(len(ROBOT_STATES))
    # a gain scales its segment's in-plane bending (constant curvature plus the prior's) and nothing else
    np.testing.assert_allclose(in1[gain1], 0.2 * (prior[0:3] + [0.8, 0, 0]))
    np.testing.assert_allclose(in2[gain2], 0.2 * (prior[6:9] + [0.5, 0, 0]))
    # the profile moves segment 1's curvature, theta (t^2 - t): its total bending is the same
    np.testing.assert_allclose(in1[profile1], [-0.16, 0.16, 0.0])
    # a twist turns its segment's bending plane along it: theta t^2 out of the plane
    np.testing.assert_allclose(out1[twist1], [0.0, 0.16, 0.0])
    np.testing.assert_allclose(out2[twist2], [0.0, 0.1, 0.0])
    touched = {gain1: [0], gain2: [6], profile1: [0], twist1: [3], twist2: [9]}
    for state, blocks in touched.items():
        others = np.delete(delta[state], [b + i for b in blocks for i in range(3)])
        assert np.all(others == 0.0), ROBOT_STATES[state]
    # on the straight robot the profile and the twists change nothing (they are not observable there)
    straight = np.array([0.0, 0.3, 0.0, -1.2, 20.0])
    prior0 = est.model.shape_model.prior_of_configuration(straight)
    np.testing.assert_array_equal(est.model._parameters(straight, prior0, h[2:]), np.tile(prior0, (3, 1)))


def test_calibrated_estimator_predict_keeps_the_stationary_spread(robot):
    log, _ = _synthetic_log(robot, 80, seed=6, noise=0.05)
    fitted = fit_shape_model(robot, log)
    model = dataclasses.replace(fitted, decay=0.9, Q=(1 - 0.9**2) * fitted.P0)
    est = CalibratedEstimator(robot, model)
    est.x[:] = 0.1
    for _ in range(200):
        est.predict()
    # Without measurements the residual's covariance tends to C, not to infinity (a random walk would),
    # and the residual to the prior; the robot's states keep their value and their spread grows.
    np.testing.assert_allclose(est.P[:12, :12], model.P0, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(est.x, [0.0] * 12 + [0.1] * len(ROBOT_STATES), atol=1e-9)
    np.testing.assert_allclose(np.diag(est.P)[12:], model.gain_P0 + 200 * model.gain_Q)


@pytest.mark.slow
def test_calibrated_estimator_beats_the_paper_ukf_on_a_held_out_run(robot):
    model = calibrate_on_run(robot, 8, seed=CALIBRATION_SEED)
    data = measure(robot, 4, seed=0, shape_model=model)
    assert data["cal_errors"].mean() < 0.8 * data["ukf_errors"].mean()


def test_run_takes_a_shape_model(robot, tmp_path, capsys):
    model = tmp_path / "model.toml"
    model.write_text(calibrate_on_run(robot, 2, seed=CALIBRATION_SEED).to_toml())
    plan = tmp_path / "plan.json"
    via_plan(robot, "case1", CASE1_TIGHT_VIA).save(plan)
    log = tmp_path / "run.csv"
    code = main(["run", "--plan", str(plan), "--log", str(log), "--shape-model", str(model), "--seed", "1"])
    assert code == 0, capsys.readouterr()
    data = read_run_log(log)
    assert np.isnan(data["psi_eta1"]).all()  # the paper's psi: not this model's state
    assert np.isfinite(data["est_body_10_x"]).all()


def test_offline_lanes_give_the_calibrated_filter_row_by_row(robot, tmp_path):
    # estimate runs stretches of a log side by side (estimation.offline); with the calibrated model's
    # own process (a decaying residual, persisting robot states) it must still be the serial filter's output.
    from tdcr_planner.estimation.calibrated_model import CalibratedEstimator
    from tdcr_planner.estimation.calibration import calibrate
    from tdcr_planner.estimation.csvlog import iter_log_chunks, observation_arc_lengths
    from tdcr_planner.estimation.offline import estimate_chunks

    calib, _ = record_calibration_log(robot, tmp_path / "calib.csv", S_MARKERS, 3, seed=CALIBRATION_SEED)
    evaluation, _ = record_calibration_log(robot, tmp_path / "eval.csv", S_MARKERS, 1, seed=1)
    model, _ = calibrate(robot, calib, "30,75,120,160")
    s = observation_arc_lengths(robot, 6)
    with evaluation.open("rb") as fh:
        chunks = list(iter_log_chunks(fh, "eval", robot))
    blocks = list(estimate_chunks(robot, chunks, s, CalibratedEstimator(robot, model), lane_rows=16,
                                  burn_in=8))
    lanes = np.concatenate([b.numbers for b in blocks])
    serial = CalibratedEstimator(robot, model)
    rows = []
    for chunk in chunks:
        for z, enc in zip(chunk.z, chunk.encoders, strict=True):
            serial.step(None if np.isnan(z[0]) else z, enc)
            rows.append(np.concatenate([serial.shape_parameters, serial.backbone(s).ravel()]))
    serial_rows = np.array(rows)
    assert len(lanes) == len(serial_rows) > 32  # more than two lanes
    np.testing.assert_allclose(lanes[:, :serial_rows.shape[1]], serial_rows, atol=1e-6)
    # it does not forget its start within a burn-in, so it runs as one lane: nothing filtered twice
    assert sum(b.refiltered for b in blocks) == 0


def _late_motion(robot: Robot, late: int = 3) -> tuple[CalibrationLog, np.ndarray]:
    """A smooth motion of a robot of steady shape parameters, its tip poses ``late`` rows late
    (a tracker's latency; the log's pose_* columns give the encoders they were measured at) and
    markers on segment 1 only, so that the tip pose is what fits segment 2: the log, and the true
    tip at each row's encoders (n, 3) mm."""
    rng = np.random.default_rng(5)
    way = _random_actuation(robot, rng, 4)
    enc = np.concatenate([np.linspace(a, b, 200, endpoint=False)
                          for a, b in zip(way[:-1], way[1:], strict=True)])
    pose = np.vstack([np.repeat(enc[:1], late, axis=0), enc[:-late]])
    beta = np.tile(0.05 * np.linspace(-1.0, 1.0, 12), (len(enc), 1))
    markers, _ = cubic_frames(robot, enc, beta, S_MARKERS[:2])
    tip, R = cubic_frames(robot, pose, beta, [robot.total_length])
    tips = np.concatenate([tip[:, 0], R[:, :, 2]], axis=1)
    log = CalibrationLog(np.arange(len(enc)), 0.04 * np.arange(len(enc)), enc, tips, markers, S_MARKERS[:2],
                         [], pose)
    return log, cubic_frames(robot, enc, beta, [robot.total_length])[0][:, 0]


def test_a_late_tip_pose_is_compared_with_the_model_where_the_robot_was(robot):
    # Compared with the model at the row's own encoders, the late pose pulls the fitted body toward
    # where the robot was; at the pose's encoders it fits where it is.
    log, true_tip = _late_motion(robot)

    def tip_error(pose_encoders):
        fitted = fit_shape_parameters(robot, log.encoders, log.markers, log.arc_lengths, log.tips,
                                      pose_encoders=pose_encoders)
        tip = cubic_frames(robot, log.encoders, fitted, [robot.total_length])[0][:, 0]
        return np.linalg.norm(tip - true_tip, axis=1)

    paired_late, at_pose = tip_error(None), tip_error(log.pose_encoders)
    assert np.median(paired_late) > 1.0 and np.median(at_pose) < 0.01 and np.max(at_pose) < 0.05  # mm


def test_the_calibrated_model_takes_the_late_poses_where_they_were_measured(robot):
    # fit_shape_model passes the poses' encoders to the fit and to the tip noise R: a noise-free
    # tracker gives R's floor, 1e-4 mm^2, where the late poses paired with the rows' encoders
    # read the motion over the latency as tracker noise.
    log, _ = _late_motion(robot)
    at_pose = fit_shape_model(robot, log)
    paired = fit_shape_model(robot, dataclasses.replace(log, pose_encoders=None))
    assert at_pose.R[0] < 1e-3 and paired.R[0] > 1e-2  # mm^2
    assert at_pose.calibration["late_tip_pose_rows"] == len(log.t) - 1  # all but the first
    assert paired.calibration["late_tip_pose_rows"] == 0


def test_the_calibration_log_reads_the_encoders_of_each_tip_pose(robot, tmp_path):
    # A log with the pose_* columns (what run writes: the encoders when the pose was measured)
    # gives them to the fit; one without gives the rows' own encoders.
    log, _ = _synthetic_log(robot, 30, seed=1, noise=0.0)
    path = write_experiment_log(tmp_path / "cal.csv", log.t, log.encoders, log.tips, log.markers)
    read = read_calibration_log(path, robot, S_MARKERS)
    assert np.array_equal(read.pose_encoders, read.encoders)
    pose = np.vstack([log.encoders[:1], log.encoders[:-1]])  # one row late
    header, *rows = path.read_text().splitlines()
    text = [header + "," + ",".join(f"pose_{c}" for c in ("q11", "q12", "q21", "q22", "z_T"))]
    text += [row + "," + ",".join(f"{v:.6f}" for v in p) for row, p in zip(rows, pose, strict=True)]
    path.write_text("\n".join(text) + "\n")
    np.testing.assert_allclose(read_calibration_log(path, robot, S_MARKERS).pose_encoders, pose, atol=1e-6)
