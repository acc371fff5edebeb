"""MPC/SQP refiner: tracking without obstacles, penalty gradient, QP against an independent solver."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from control_plans import CASE1_TIGHT_VIA, via_plan
from tdcr_planner import Robot
from tdcr_planner.control import MPCRefiner, MPCSettings, Reference
from tdcr_planner.control.base import rate_limited
from tdcr_planner.control.refiner import barrier
from tdcr_planner.model.rate_limit import limit_step
from tdcr_planner.world.scene import Scene


def cc_points(robot, ctl, q_a):
    """The constant-curvature body at the controller's arc lengths (a perfect 'estimate')."""
    return robot.body_points(robot.to_configuration(q_a), ctl.arc_lengths)


@pytest.fixture(scope="module")
def case1_plan():
    return via_plan(Robot.default(), "case1", CASE1_TIGHT_VIA)


def closest_cycle(plan, ctl, ref):
    """Cycle of the reference where the plan passes closest to an obstacle."""
    gaps = [plan.scene.clearance_of_points(cc_points(plan.robot, ctl, a), ctl.arc_lengths, 6.0).minimum
            for a in ref.actuation]
    return int(np.argmin(gaps))


def test_no_obstacles_tracks_the_reference_from_an_offset_start(robot, case1_plan):
    free = Scene(name="empty")
    ctl = MPCRefiner(robot, free)
    ref = Reference.from_plan(case1_plan, hold_s=2.0)
    a = ref.actuation[0] + np.array([1.5, -1.0, 1.0, 0.5, 2.0])  # start off the plan
    errors = []
    for k in range(ref.cycles):
        res = ctl.step(a, cc_points(robot, ctl, a), ref.window(k, ctl.horizon))
        assert res.success and res.status in ("solved", "max_iterations")
        a = res.command  # a perfect actuator on the model
        x = ctl.shape_state(cc_points(robot, ctl, a))
        errors.append(np.linalg.norm(x[:3] - ref.tip[min(k + 1, ref.cycles - 1)]))
    assert errors[0] > 2.0
    assert max(errors[ref.motion_cycles // 2:]) < 0.5
    assert errors[-1] < 0.05


def test_on_the_plan_without_obstacles_the_correction_vanishes(robot, case1_plan):
    ctl = MPCRefiner(robot, Scene(name="empty"))
    ref = Reference.from_plan(case1_plan)
    k = 5
    res = ctl.step(ref.actuation[k], cc_points(robot, ctl, ref.actuation[k]), ref.window(k, ctl.horizon))
    # Only the linearisation error of the model is left to correct: well below the rate scale.
    assert np.max(np.abs(res.x)) < 0.5
    np.testing.assert_allclose(res.command, ref.actuation[k + 1], atol=0.03)


def test_quadratic_part_equals_an_explicit_rollout(robot, case1_plan):
    ctl = MPCRefiner(robot, case1_plan.scene)
    ref = Reference.from_plan(case1_plan)
    a = ref.actuation[10] + 0.3
    w = ref.window(10, ctl.horizon)
    prob = ctl.linearise(a, cc_points(robot, ctl, a), w)
    rng = np.random.default_rng(3)
    dU = rng.normal(0.0, 2.0, (ctl.control_horizon, 5))
    moved, cost = np.zeros(6), 0.0
    Q, R, T = np.array(ctl.settings.q_weights), np.array(ctl.settings.r_weights), ctl.period
    for i in range(ctl.horizon):
        moved = moved + prob.B @ dU[min(i, ctl.control_horizon - 1)]
        x = prob.x0 + (w.state[i] - w.current) + moved  # the plan's motion plus the corrections
        cost += np.sum(Q * (x - w.state[i]) ** 2)
    cost += sum(np.sum(R * (T * du) ** 2) for du in dU)
    v = dU.reshape(-1)
    assert v @ prob.H @ v + 2 * prob.f @ v + prob.const == pytest.approx(cost, rel=1e-10)


def test_penalty_gradient_matches_finite_differences(robot, case1_plan):
    ctl = MPCRefiner(robot, case1_plan.scene)
    ref = Reference.from_plan(case1_plan)
    k = closest_cycle(case1_plan, ctl, ref)
    a = ref.actuation[k]
    prob = ctl.linearise(a, cc_points(robot, ctl, a), ref.window(k, ctl.horizon))
    dU = np.random.default_rng(0).normal(0.0, 1.0, 5 * ctl.control_horizon)
    value, rho, grad, hess = ctl.penalty(prob, dU, derivatives=True)
    assert rho.min() < 5.0  # the obstacle is close: the penalty is active
    h = 1e-5
    fd = np.array([(ctl.penalty(prob, dU + h * e)[0] - ctl.penalty(prob, dU - h * e)[0]) / (2 * h)
                   for e in np.eye(len(dU))])
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    assert np.all(np.linalg.eigvalsh(hess) >= -1e-9 * np.abs(hess).max())  # Gauss-Newton: PSD


def test_barrier_is_continuous_with_its_linear_extension():
    eps = 1.0
    rf = np.sqrt(eps / 3)
    phi, dphi, _ = barrier(np.array([rf - 1e-9, rf + 1e-9]), eps)
    assert phi[0] == pytest.approx(phi[1], abs=1e-8)
    assert dphi[0] == pytest.approx(dphi[1], rel=1e-6)
    assert barrier(-5.0, eps)[0] > barrier(0.0, eps)[0] > barrier(rf, eps)[0]  # pushes out even inside


def test_barrier_with_an_influence_distance_vanishes_past_it_with_its_slope():
    eps, r0 = 1.0, 6.0
    rho = np.array([-1.0, 0.2, 2.0, 5.0, r0 - 1e-7, r0 + 1e-7, 9.0, 50.0])
    phi, dphi, d2phi = barrier(rho, eps, r0)
    full, dfull, d2full = barrier(rho, eps)
    assert np.all(phi[-3:] == 0.0) and np.all(dphi[-3:] == 0.0) and np.all(d2phi[-3:] == 0.0)
    assert phi[4] == pytest.approx(0.0, abs=1e-10) and dphi[4] == pytest.approx(0.0, abs=1e-7)  # C1 at r0
    p0, d0, _ = barrier(r0, eps)
    np.testing.assert_allclose(phi[:5], full[:5] - p0 - d0 * (rho[:5] - r0))
    np.testing.assert_allclose(dphi[:5], dfull[:5] - d0)
    np.testing.assert_allclose(d2phi[:5], d2full[:5])
    assert np.all(np.diff(phi[:6]) < 0)  # still a push away everywhere inside


def test_at_the_goal_the_tip_is_steered_from_the_settled_tip_and_the_mid_is_free(robot, case1_plan):
    """In the final hold the MPC steers from ``settled_tip``, leaves the mid's error out, and a far
    obstacle's barrier is off; during the motion a far obstacle still pushes (the paper's barrier)."""
    ref = Reference.from_plan(case1_plan)
    k = ref.cycles - 1
    a = ref.actuation[k]
    far = Scene(centers=[ref.tip[k] + [0.0, 0.0, 14.0]], radii=[1.0], clearance=2.0, name="far")
    ctl = MPCRefiner(robot, far)
    points = cc_points(robot, ctl, a)
    points[:] += [0.0, 3.0, 0.0]  # a deformed body: tip and mid both 3 mm off their references
    window = ref.window(k, ctl.horizon)
    moving = ctl.linearise(a, points, window)
    assert np.linalg.norm(moving.f) > 0 and ctl.penalty(moving, np.zeros(5 * ctl.control_horizon))[0] > 0
    tip = ref.tip[k] + [1.0, 0.0, 0.0]
    ctl.settled_tip = tip
    goal = ctl.linearise(a, points, window)
    np.testing.assert_allclose(goal.x0[:3], tip)
    E = np.concatenate([tip - window.current[:3], np.zeros(3)])
    np.testing.assert_allclose(goal.f, (ctl._C.T @ (np.broadcast_to(E, window.state.shape) * ctl._Q) @ goal.B)
                               .reshape(-1))
    assert ctl.penalty(goal, np.zeros(5 * ctl.control_horizon))[0] == 0.0  # 14 mm away: past 2 + 4 mm
    res = ctl.step(a, points, window)
    assert res.success
    # the commanded move takes the tip back towards the goal along x, not towards the mid's reference
    moved = ctl.shape_state(cc_points(robot, ctl, res.command)) - ctl.shape_state(cc_points(robot, ctl, a))
    assert moved[0] < -0.05 and abs(moved[1]) < abs(moved[0])


def test_sqp_solution_matches_an_independent_solver(robot, case1_plan):
    s = MPCSettings(max_iterations=40, tolerance=1e-14, osqp_eps=1e-9, osqp_max_iter=20000)
    ctl = MPCRefiner(robot, case1_plan.scene, s)
    ref = Reference.from_plan(case1_plan)
    k = closest_cycle(case1_plan, ctl, ref)
    a = ref.actuation[k] + np.array([0.5, 0.5, -0.5, 0.3, 0.0])
    pts, w = cc_points(robot, ctl, a), ref.window(k, ctl.horizon)
    res = ctl.step(a, pts, w)
    assert res.success
    prob = ctl.linearise(a, pts, w)
    lo, hi, _ = ctl._bounds(a, prob)
    A = ctl._A.copy()

    def gradient(x):
        return 2 * prob.H @ x + 2 * prob.f + ctl.penalty(prob, x, derivatives=True)[2]

    up, low = np.isfinite(hi), np.isfinite(lo)
    constraints = [{"type": "ineq", "fun": lambda x: hi[up] - A[up] @ x, "jac": lambda x: -A[up]},
                   {"type": "ineq", "fun": lambda x: A[low] @ x - lo[low], "jac": lambda x: A[low]}]
    ref_sol = minimize(lambda x: ctl.objective(prob, x), np.zeros(A.shape[1]), jac=gradient, method="SLSQP",
                       constraints=constraints, options={"ftol": 1e-14, "maxiter": 1000})
    assert ref_sol.success, ref_sol.message
    assert res.fun == pytest.approx(ref_sol.fun, rel=1e-8)
    np.testing.assert_allclose(res.x.reshape(-1), ref_sol.x, atol=1e-3)


def test_rates_and_command_stay_within_the_limits(robot, case1_plan):
    ctl = MPCRefiner(robot, case1_plan.scene)
    ref = Reference.from_plan(case1_plan)
    a = ref.actuation[0] + np.array([-6.0, 6.0, 5.0, -5.0, 25.0])  # far off: the MPC wants large rates
    res = ctl.step(a, cc_points(robot, ctl, a), ref.window(0, ctl.horizon))
    assert res.success
    assert np.all(np.abs(res.rate) <= robot.actuation_rate_max + 1e-6)
    assert np.max(np.abs(res.rate) / robot.actuation_rate_max) > 0.99  # saturated, not ignored
    np.testing.assert_allclose(robot.clip_actuation(res.command), res.command)


def test_limit_step_per_axis_or_on_the_line_to_the_target(robot):
    step = robot.actuation_rate_max * 0.04  # 0.8 mm per axis
    start, target = np.zeros(5), np.array([2.0, 0.4, 0.0, 0.0, -0.2])
    q, limited = limit_step(robot, start, target, 0.04)
    np.testing.assert_array_equal(q, [step[0], 0.4, 0.0, 0.0, -0.2])  # each axis on its own
    assert limited
    q, limited = limit_step(robot, start, target, 0.04, straight=True)
    np.testing.assert_allclose(q, target * step[0] / 2.0)  # one scale: on the segment to the target
    assert limited
    near = np.array([0.1, -0.3, 0.2, 0.0, 0.5])
    for straight in (False, True):
        q, limited = limit_step(robot, start, near, 0.04, straight=straight)
        np.testing.assert_array_equal(q, near)
        assert not limited


def test_failed_qp_falls_back_to_the_plan_command(robot, case1_plan):
    ctl = MPCRefiner(robot, case1_plan.scene, MPCSettings(osqp_max_iter=1))
    ref = Reference.from_plan(case1_plan)
    a = ref.actuation[3] + 1.0
    res = ctl.step(a, cc_points(robot, ctl, a), ref.window(3, ctl.horizon))
    assert (res.status, res.success) == ("fallback", False)
    assert res.message == "OSQP: maximum iterations reached; sent the plan's command"
    np.testing.assert_allclose(res.command, rate_limited(robot, a, ref.actuation[4], ctl.period))


def test_invalid_qp_data_falls_back_without_osqp_printing(robot, case1_plan, capfd):
    ctl = MPCRefiner(robot, case1_plan.scene)
    ref = Reference.from_plan(case1_plan)
    a = ref.actuation[3]
    points = cc_points(robot, ctl, a)
    points[4] = np.nan  # e.g. a diverged estimate
    res = ctl.step(a, points, ref.window(3, ctl.horizon))
    assert (res.status, res.success) == ("fallback", False)
    assert res.message.startswith("QP data invalid (non-finite")
    assert np.all(np.isfinite(res.command))
    assert capfd.readouterr().out == ""  # OSQP was never handed the bad data


def test_settings_are_validated():
    with pytest.raises(ValueError, match=r"^q_weights must be 6 numbers >= 0, got \(1, 2\)$"):
        MPCSettings(q_weights=(1, 2))
    with pytest.raises(ValueError, match=r"^influence_mm must be > 0 \(math.inf: everywhere\), got 0$"):
        MPCSettings(influence_mm=0)
    with pytest.raises(ValueError, match="^horizon must be a positive integer, got 0$"):
        MPCSettings(horizon=0)


def test_window_of_the_wrong_length_is_refused(robot, case1_plan):
    ctl = MPCRefiner(robot, case1_plan.scene)
    ref = Reference.from_plan(case1_plan)
    a = ref.actuation[0]
    with pytest.raises(ValueError, match="^reference window has 4 steps, the refiner needs 10$"):
        ctl.step(a, cc_points(robot, ctl, a), ref.window(0, 4))


def test_predicted_actuation_respects_the_position_limit(robot, case1_plan):
    from tdcr_planner.control import ReferenceWindow

    ctl = MPCRefiner(robot, Scene(name="empty"))
    a = Reference.from_plan(case1_plan).actuation[20].copy()
    a[4] = robot.z_max - 0.2
    pts = cc_points(robot, ctl, a)
    x0 = ctl.shape_state(pts)
    up = np.array([0, 0, 10.0, 0, 0, 10.0])  # the reference is 10 mm higher: the MPC wants +z
    N = ctl.horizon
    w = ReferenceWindow(np.repeat(a[None], N + 1, axis=0), np.zeros((N, 5)), np.repeat((x0 + up)[None], N, 0),
                        x0 + up)
    res = ctl.step(a, pts, w)
    assert res.success
    z = a[4] + ctl.period * (ctl._C @ res.x)[:, 4]  # C counts the steps each move is applied
    assert z.max() <= robot.z_max + 1e-4
    assert z.max() > robot.z_max - 0.01  # it does go as far as it may


def _reference(robot, act, period=0.04):
    q = robot.to_configuration(act)
    return Reference(period, act, robot.tip_position(q), robot.mid_position(q), len(act) - 1)


def test_refiner_solves_a_full_speed_reference_that_reverses_within_its_horizon():
    # `run --speed 1` times the plan at the full rate limits; a reversal of z_T inside the held
    # move's steps left that move lo = hi = 0 up to round-off, and lo > hi made every such cycle
    # a "QP data invalid" fallback.
    robot, T = Robot.default(), 0.04
    ctl = MPCRefiner(robot, Scene(name="empty"), period=T)
    step = robot.actuation_rate_max[4] * T
    z = 20.0 + np.concatenate([np.arange(6) * step, 5 * step - np.arange(1, 10) * step])
    act = np.tile([-1.0, -1.5, -0.5, -0.7, 0.0], (len(z), 1))
    act[:, 4] = z
    ref = _reference(robot, act, T)
    for k in range(4):
        points = robot.body_points(robot.to_configuration(act[k]), ctl.arc_lengths)
        res = ctl.step(act[k], points, ref.window(k, ctl.horizon))
        assert res.success and res.status != "fallback", res.message
        np.testing.assert_allclose(res.command, act[k + 1], atol=1e-6)


def _noisy_commands(robot, plan, settings, seed):
    """Commands (n, 5) mm of a perfect actuator on the model whose estimated body is the model's
    plus 0.5 mm of white noise per cycle, as a tracker's noise reaches the estimate."""
    ctl = MPCRefiner(robot, Scene(name="empty"), settings)
    ref = Reference.from_plan(plan)
    rng = np.random.default_rng(seed)
    a, out = ref.actuation[0].copy(), []
    for k in range(ref.motion_cycles):
        noisy = cc_points(robot, ctl, a) + 0.5 * rng.standard_normal(3)
        a = ctl.step(a, noisy, ref.window(k, ctl.horizon)).command
        out.append(a)
    return np.array(out), ref


def test_the_tracking_filter_keeps_the_estimates_noise_from_the_commands(robot, case1_plan):
    # Steering the estimate as it is (the paper's, tracking_filter_s = 0) sends its noise to the
    # actuators: the commands' second difference is several times the filtered one's.
    chatter = {}
    for tau in (0.0, MPCSettings().tracking_filter_s):
        cmd, ref = _noisy_commands(robot, case1_plan, MPCSettings(tracking_filter_s=tau), 3)
        chatter[tau] = float(np.median(np.linalg.norm(np.diff(cmd, 2, axis=0), axis=1)))
        # either way the motion follows the plan
        assert np.linalg.norm(cmd[-1] - ref.actuation[ref.motion_cycles]) < 1.0
    assert MPCSettings().tracking_filter_s > 0
    assert chatter[MPCSettings().tracking_filter_s] < 0.5 * chatter[0.0]


def test_the_tracking_state_smooths_the_offset_from_the_nominal_body(robot, case1_plan):
    ctl = MPCRefiner(robot, Scene(name="empty"), MPCSettings(tracking_filter_s=0.2), period=0.04)
    a = case1_plan.actuations[3]
    nominal = ctl.shape_state(cc_points(robot, ctl, a))
    offset = np.array([1.0, -2.0, 0.5])
    first = ctl.tracking_state(a, cc_points(robot, ctl, a) + offset)  # the first takes it whole
    np.testing.assert_allclose(first, nominal + np.tile(offset, 2), atol=1e-9)
    # then a change is smoothed twice: s1 = 1 - 2 w, s2 = 1 - 2 w^2 of the offset, 2 s1 - s2 taken
    later = ctl.tracking_state(a, cc_points(robot, ctl, a) - offset)
    w = 1.0 - np.exp(-0.04 / 0.2)
    np.testing.assert_allclose(later, nominal + np.tile(offset * (1 - 4 * w + 2 * w * w), 2), atol=1e-9)
    # a steady change of the offset is followed without lag once the smoothing has settled
    for k in range(200):
        ramp = ctl.tracking_state(a, cc_points(robot, ctl, a) + 0.01 * k * offset)
    np.testing.assert_allclose(ramp, nominal + np.tile(0.01 * 199 * offset, 2), atol=1e-6)
    ctl.reset()  # a new run forgets it
    np.testing.assert_allclose(ctl.tracking_state(a, cc_points(robot, ctl, a)), nominal, atol=1e-9)
    # 0 is the estimated body's own tip and mid
    raw = MPCRefiner(robot, Scene(name="empty"), MPCSettings(tracking_filter_s=0.0))
    pts = cc_points(robot, raw, a) + offset
    raw.tracking_state(a, cc_points(robot, raw, a))
    np.testing.assert_allclose(raw.tracking_state(a, pts), raw.shape_state(pts))


@pytest.mark.parametrize("tau", [-0.1, float("nan"), 61.0, "0.1"])
def test_a_tracking_filter_outside_its_range_is_refused(tau):
    with pytest.raises(ValueError, match="tracking_filter_s"):
        MPCSettings(tracking_filter_s=tau)


def test_a_non_finite_estimate_falls_back_once_and_the_filter_recovers(robot, case1_plan):
    # One cycle whose estimated tip is NaN falls back; the next ones solve (the filter keeps
    # what it had, and no NaN stays in it).
    ctl = MPCRefiner(robot, case1_plan.scene)
    ref = Reference.from_plan(case1_plan)
    statuses = []
    for k in range(3, 9):
        a = ref.actuation[k]
        points = cc_points(robot, ctl, a)
        if k == 4:
            points[-1] = np.nan
        statuses.append(ctl.step(a, points, ref.window(k, ctl.horizon)).status)
    assert statuses[1] == "fallback"
    assert "fallback" not in statuses[:1] + statuses[2:]
