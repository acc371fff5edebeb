"""The Cosserat-rod plant: special cases with known answers, warm start, configuration."""

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_bvp

from tdcr_planner.errors import ConfigError, InputError
from tdcr_planner.link.sim import SimLink
from tdcr_planner.model.robot import Robot
from tdcr_planner.pipeline import load_robot
from tdcr_planner.sim import CosseratParams, CosseratPlant, FrictionPlant, make_plant
from tdcr_planner.sim.cosserat import CosseratRod

ROBOT = Robot.default()
S = np.linspace(0.0, ROBOT.total_length, 40)
FRICTIONLESS = dict(friction_coefficient=0.0, routing_wrap_per_mm=0.0, tolerance=1e-10)
# A single flexible rod: no rigid link or tip, 150 mm long.
ROD = Robot(link_length=0.0, tip_length=0.0)


def _tangent_angle(plant, s):
    t = plant.rotations(s)[:, :, 2]
    return np.arctan2(t[:, 0], t[:, 2])


def test_no_tension_change_is_straight():
    plant = CosseratPlant(ROBOT, q_a0=[0, 0, 0, 0, 20.0])
    np.testing.assert_allclose(plant.backbone(S), np.c_[np.zeros((40, 2)), 160.0 + S], atol=1e-9)
    np.testing.assert_allclose(plant.tip_pose()[1], [0, 0, 1], atol=1e-12)
    # All eight tendons alike: equal tensions, above the pretension by the friction they pull against.
    assert np.ptp(plant.tensions[:4]) < 1e-9 and np.all(plant.tensions >= plant.params.pretension)


def test_frictionless_stiff_tendons_are_constant_curvature():
    params = CosseratParams(tendon_stiffness=1e12, **FRICTIONLESS)
    for q in ([1.2, 0.4, 0.8, -1.9, 30.0], [0.3, -2.5, 1.5, 2.0, 0.0]):
        plant = CosseratPlant(ROBOT, params, q_a0=ROBOT.to_actuation(q))
        assert np.abs(plant.backbone(S) - ROBOT.body_points(q, S)).max() < 1e-6  # mm
        np.testing.assert_allclose(plant.tip_pose()[1], ROBOT.tip_direction(q), atol=1e-8)


def test_frictionless_tensions_give_the_pure_moment_arc():
    # Tension as input: tendon 0 (+x, segment 1) and tendon 4 (+x, segment 2) pulled harder than their
    # antagonists bend each segment by M L / EI, M = r (T - T'), segment 1 carrying segment 2's tendons.
    params = CosseratParams(**FRICTIONLESS)
    rod = CosseratRod(ROBOT, params)
    T = np.array([0.9, 0.5, 0.5, 0.5, 0.7, 0.5, 0.5, 0.5])
    _, pieces, _, y_tip = rod.integrate(T)
    r, EI = ROBOT.tendon_radius, params.bending_stiffness
    theta1 = r * (T[0] - T[2] + T[4] - T[6]) * ROBOT.segment1_length / EI
    theta2 = r * (T[4] - T[6]) * ROBOT.segment2_length / EI
    q = [theta1, 0.0, theta2, 0.0, 0.0]
    np.testing.assert_allclose(y_tip[0, :3], ROBOT.tip_position(q), atol=1e-6)
    s1 = np.linspace(0, ROBOT.segment1_length, 7)
    points = np.array([pieces[0](s)[:3] for s in s1])
    np.testing.assert_allclose(points, ROBOT.body_points(q, s1), atol=1e-6)


def test_helical_tendons_under_equal_tension_twist_a_straight_rod():
    # Closed form: tendons wound at tau rad/mm under tension T twist the rod by the moment sum T r^2 tau
    # against GJ stiffened by sum T r^2; by symmetry the rod stays straight. Segment 1 carries all
    # eight tendons, segment 2 its own four; the link does not twist.
    tau = 0.004
    plant = CosseratPlant(ROBOT, CosseratParams(routing_helix_per_mm=tau, **FRICTIONLESS), q_a0=[0] * 5)
    T, r2, GJ = plant.tensions, ROBOT.tendon_radius**2, plant.params.torsional_stiffness
    rate = [-tau * r2 * t / (GJ + r2 * t) for t in (T.sum(), T[4:].sum())]
    angle = rate[0] * ROBOT.segment1_length + rate[1] * ROBOT.segment2_length
    frames = plant.rotations([ROBOT.segment1_length, ROBOT.total_length])
    np.testing.assert_allclose(frames[:, :, 2], [[0, 0, 1]] * 2, atol=1e-9)  # straight
    twist = np.arctan2(frames[:, 1, 0], frames[:, 0, 0])
    np.testing.assert_allclose(twist, [rate[0] * ROBOT.segment1_length, angle], atol=1e-8)
    assert abs(angle) > 0.01  # rad: the case is not trivially zero
    # Bent, the helix turns the bending plane along the rod (the shape leaves the plane of q's phi).
    q = [1.0, 0.0, 1.0, 0.0, 0.0]
    bent = CosseratPlant(ROBOT, CosseratParams(routing_helix_per_mm=tau, **FRICTIONLESS),
                         q_a0=ROBOT.to_actuation(q))
    assert np.abs(bent.backbone(S)[:, 1]).max() > 1.0  # mm out of the x-z plane


def test_tip_moment_on_slack_tendons_bends_a_circle():
    params = CosseratParams(pretension=0.0, **FRICTIONLESS)
    rod = CosseratRod(ROD, params, tip_moment=[0.0, 2.0, 0.0])  # N mm about +y: bends toward +x
    rod.displacement = np.full(8, 20.0)  # every tendon paid out 20 mm: slack
    sol, _ = rod.solve(rod.initial_guess(), None)
    assert np.all(sol.x[:8] < 0)  # slack: no tension
    theta1, theta2 = 2.0 * np.array([ROD.segment1_length, ROD.segment2_length]) / params.bending_stiffness
    np.testing.assert_allclose(sol.tip_state[:3], ROD.tip_position([theta1, 0, theta2, 0, 0]), atol=1e-6)


def test_cantilever_with_a_tip_force_matches_the_elastica():
    params = CosseratParams(pretension=0.0, **FRICTIONLESS)
    F, L, EI = 0.05, ROD.total_length, params.bending_stiffness  # N, mm, N mm^2: a large deflection
    rod = CosseratRod(ROD, params, tip_force=[F, 0.0, 0.0])
    rod.displacement = np.full(8, 20.0)
    sol, _ = rod.solve(rod.initial_guess(), None)

    # Independent: the planar elastica theta'' = -(F / EI) cos(theta), theta(0) = 0, theta'(L) = 0,
    # with x' = sin(theta), z' = cos(theta), by solve_bvp.
    def f(s, y):
        return np.vstack([y[1], -(F / EI) * np.cos(y[0]), np.sin(y[0]), np.cos(y[0])])

    def bc(ya, yb):
        return np.array([ya[0], yb[1], ya[2], ya[3]])

    s = np.linspace(0, L, 50)
    ref = solve_bvp(f, bc, s, np.vstack([s / L, np.ones_like(s) / L, 0 * s, s]), tol=1e-10, max_nodes=10**5)
    assert ref.success
    x_tip, z_tip = ref.sol(L)[2:]
    assert x_tip > 0.3 * L  # well beyond the linear range
    np.testing.assert_allclose(sol.tip_state[:3], [x_tip, 0.0, ROD.base_length + z_tip], atol=1e-5)


def test_friction_makes_curvature_vary_and_depend_on_history():
    target = ROBOT.to_actuation([1.2, 0.0, 0.0, 0.0, 0.0])
    loading = CosseratPlant(ROBOT)
    for _ in range(20):
        loading.step(target, 0.04)
    s = np.array([5.0, 10.0, 60.0, 65.0])
    a = _tangent_angle(loading, s)
    kappa_base, kappa_end = (a[1] - a[0]) / 5.0, (a[3] - a[2]) / 5.0
    assert kappa_base > 1.05 * kappa_end > 0  # pulled in: tension, and curvature, decay distally
    unloading = CosseratPlant(ROBOT, q_a0=ROBOT.to_actuation([1.5, 0.0, 0.0, 0.0, 0.0]))
    for _ in range(20):
        unloading.step(target, 0.04)
    assert np.linalg.norm(unloading.tip_pose()[0] - loading.tip_pose()[0]) > 0.5  # hysteresis, mm
    assert loading.friction_state[0] == pytest.approx(1.0)
    assert unloading.friction_state[0] < 0


def test_warm_start_converges_to_the_cold_start():
    plant = CosseratPlant(ROBOT)
    rng = np.random.default_rng(3)
    target = ROBOT.to_actuation([1.0, 0.7, 0.9, -2.0, 10.0])
    for k in range(30):
        if k == 15:
            target = ROBOT.to_actuation([0.5, 2.0, 1.3, 1.0, 30.0]) + 0.1 * rng.standard_normal(5)
        plant.step(target, 0.04)
    cold, _ = plant.rod.solve(plant.rod.initial_guess(), None)
    # Both within the root finder's stop (1e-4 mm of tendon length) of the same root.
    np.testing.assert_allclose(cold.x, plant.solution.x, atol=1e-5)  # N
    np.testing.assert_allclose(cold.tip_state[:3] + [0, 0, plant.q_a[4]], plant.tip_pose()[0], atol=1e-3)


def test_gravity_sags_a_bent_robot():
    q_a = ROBOT.to_actuation([1.2, 0.0, 0.3, 0.0, 0.0])
    light = CosseratPlant(ROBOT, q_a0=q_a)
    heavy = CosseratPlant(ROBOT, CosseratParams(mass_per_length_g=0.02), q_a0=q_a)
    assert heavy.rod.loaded and np.abs(heavy.solution.residual).max() < 1e-4
    drop = light.tip_pose()[0][2] - heavy.tip_pose()[0][2]
    assert drop > 0.1  # mm


def test_plant_interface_and_limits():
    plant = CosseratPlant(ROBOT)
    plant.step([-100.0, 0, 0, 0, 0], 0.04)
    assert plant.limit_hit
    np.testing.assert_allclose(plant.encoders(), plant.q_a)
    assert plant.backbone([0.0, 20.0]).shape == (2, 3) and plant.friction_state.shape == (2,)
    with pytest.raises(InputError, match="5 finite"):
        plant.step([0, 0, 0], 0.04)
    link = SimLink(ROBOT, rng=0, model="cosserat")
    link.open()
    link.send(ROBOT.to_actuation([0.5, 0.0, 0.5, 1.0, 5.0]))
    fb = link.receive()
    assert isinstance(link.plant, CosseratPlant) and fb.encoders.shape == (5,)
    assert link.truth().backbone.shape == (41, 3)


def test_plant_model_from_the_robot_file_and_its_errors(tmp_path: Path):
    text = ROBOT.to_toml()
    good = tmp_path / "cosserat.toml"
    good.write_text(text + '\n[plant]\nmodel = "cosserat"\nbending_stiffness = 200.0\n')
    robot = load_robot(good)
    plant = make_plant(robot)
    assert isinstance(plant, CosseratPlant) and plant.params.bending_stiffness == 200.0
    assert isinstance(make_plant(robot, "friction"), FrictionPlant)  # --plant overrides the file
    bad = tmp_path / "bad.toml"
    bad.write_text(text + '\n[plant]\nmodel = "cosserat"\nbending_stifness = 200.0\n')
    with pytest.raises(ConfigError, match="bending_stifness"):
        load_robot(bad)
    bad.write_text(text + '\n[plant]\nmodel = "cosserat"\ntendon_stiffness = 0\n')
    with pytest.raises(ConfigError, match="tendon_stiffness"):
        load_robot(bad)
    bad.write_text(text + '\n[plant]\nmodel = "rubber"\n')
    with pytest.raises(ConfigError, match="model = 'rubber'"):
        load_robot(bad)
    with pytest.raises(InputError, match="unknown plant model 'rubber'"):
        make_plant(ROBOT, "rubber")


def test_plant_option_of_the_commands(capsys, tmp_path):
    from helpers import one_line_error, run_cli
    from tdcr_planner.cli import build_parser

    parser = build_parser()
    for argv in (["run", "--plan", "p.json", "--log", "l.csv"], ["sim-server"],
                 ["reproduce", "table4", "--out", "o"]):
        assert parser.parse_args(argv + ["--plant", "cosserat"]).plant == "cosserat"
        assert parser.parse_args(argv).plant is None
    code, _, err = run_cli(capsys, "reproduce", "table2", "--plant", "cosserat", "--out", tmp_path)
    assert code == 2
    one_line_error(err, "--plant applies to table4 and table5, not table2")


def test_simulate_runs_the_cosserat_plant_and_checks_the_name():
    import tdcr_planner as tp
    from control_plans import CASE1_TIGHT_VIA, via_plan

    plan = via_plan(ROBOT, "case1", CASE1_TIGHT_VIA, n=10)
    with pytest.raises(InputError, match="unknown plant model 'rubber'"):
        tp.simulate(plan, refiner="none", force=True, settings=tp.SimulationSettings(plant="rubber"))
    with pytest.raises(InputError, match="plant applies to a link simulate opens"):
        tp.simulate(plan, refiner="none", link=SimLink(ROBOT, q_a0=plan.actuations[0]),
                    settings=tp.SimulationSettings(plant="cosserat"),
                    force=True)
    run = tp.simulate(plan, refiner="none", force=True,
                      settings=tp.SimulationSettings(plant="cosserat", max_cycles=3))
    assert run.cycles == 3
