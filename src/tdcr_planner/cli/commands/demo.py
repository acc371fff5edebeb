"""``tdcr-planner demo``: a first look at what the library does, written to one folder."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ...io.files import write_json
from .. import OBSTACLE_NUMBERING, CliError, add_robot_option, load_robot, make_output_folder, which_obstacles
from ..progress import add_quiet_option, fraction_progress, progress_bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="solve the paper's test points, plan case3 with CoDE, draw both")
    p.add_argument("--out", type=Path, default=Path("demo-out"), help="output folder")
    add_robot_option(p)
    add_quiet_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ...model.robot import PAPER_GOAL, PAPER_START
    from ...viz.figures import save_figure
    from ...viz.robot3d import draw_frames, draw_robot, new_axes, set_equal_aspect

    robot = load_robot(args.robot)
    targets = np.stack([PAPER_START, PAPER_GOAL])
    res = robot.inverse(targets)
    if not res.success.all():
        raise CliError(f"demo: the paper's test points are not reachable: {res.message}", 3)
    make_output_folder(args.out, folder=True)
    fig, ax = new_axes()
    for q, name, c in zip(res.q, ("P_ST", "P_ED"), ("C0", "C1"), strict=True):
        tip = ", ".join(f"{v:.1f}" for v in robot.tip_position(q))
        draw_robot(ax, robot, q, color=c, label=f"{name} ({tip}) mm")
        draw_frames(ax, robot, q)
    set_equal_aspect(ax, np.concatenate([robot.backbone(res.q).reshape(-1, 3), [[0, 0, 0]]]))
    ax.legend(loc="upper left")
    ax.set_title("Least-bending IK of the paper's test points")
    png = args.out / "ik_test_points.png"
    save_figure(fig, png, dpi=120, tight=False)
    write_json(args.out / "ik_test_points.json",
               {"targets_mm": targets, "q": res.q, "residual_mm": res.residual_mm})
    print(f"wrote {png} and {args.out / 'ik_test_points.json'}")
    code = _plan_case3(robot, args.out, args.quiet)
    return _run_case3(args.out, code, args.quiet)


def _plan_case3(robot, out: Path, quiet: bool) -> int:
    """Plan the cluttered built-in scene with CoDE (Table 1 settings, seed 0); plan file and figure."""
    from ...planning.planner import plan
    from ...viz.plan_plots import plot_plan
    from ...world.scene import load_scene

    with fraction_progress("demo: CoDE case3", quiet=quiet) as progress:
        result = plan(robot, load_scene("case3"), "code", rng=0, progress=progress)
    result.save(out / "plan_case3.json")
    plot_plan(result, out / "plan_case3.png")
    m = result.metrics
    state = "collision-free" if m["collision_free"] else "NOT collision-free"
    print(f"wrote {out / 'plan_case3.json'} and {out / 'plan_case3.png'}: CoDE on case3, fitness "
          f"{m['fitness']:.1f}, tip path {m['tip_path_length_mm']:.1f} mm, min clearance "
          f"{m['min_clearance_mm']:.2f} mm, {state}, {m['time_s']:.1f} s")
    return 0 if m["collision_free"] else 3


def _run_case3(out: Path, plan_code: int, quiet: bool) -> int:
    """Run the case-3 plan in the hybrid loop (UKF + MPC) on the simulated friction robot.

    Writes the run log, the run figure, the planned-vs-actual figure and
    ``SUMMARY.md``; exit 4 when the true body collided, else the planner's code.
    """
    from ...control.loop import EXIT_COLLIDED
    from ...io.files import atomic_write_text
    from ...io.runlog import read_run_log
    from ...pipeline import SimulationSettings, simulate
    from ...planning.plan import Plan
    from ...viz.interactive import write_html
    from ...viz.run_plots import figure13, plot_run
    from ...viz.views import view_data

    plan = Plan.load(out / "plan_case3.json")
    # Forced: a plan that is not certified is still shown running, with its warning and its exit code.
    with progress_bar(None, "demo: hybrid loop", quiet=quiet, unit="cycle") as bar:
        def cycle_done(k: int, row: dict) -> None:
            bar.update(1)

        res = simulate(plan, refiner="mpc", seed=0, log=out / "run_case3.csv", force=True,
                       callback=cycle_done, settings=SimulationSettings(progress=None))
    s = res.summary()
    log = read_run_log(out / "run_case3.csv")
    plot_run(log, plan.scene, out / "run_case3.png", title=f"hybrid loop on case3 ({s.result})")
    figure13(log, plan.scene, out / "run_case3_paths.png", title="case3: planned (dashed) vs actual paths")
    write_html(view_data(out / "run_case3.csv"), out / "run_case3.html")
    m = plan.metrics
    preset = _preset_words(plan.info.get("preset", "default"))
    intruded = which_obstacles(s.intruded_obstacles)
    intruded += f" ({OBSTACLE_NUMBERING})" if s.intruded_obstacles else ""
    atomic_write_text(out / "SUMMARY.md", "\n".join([
        "# tdcr-planner demo: the hybrid pipeline on case3",
        "",
        f"1. **Offline plan** (CoDE, {preset}, seed 0): tip path {m['tip_path_length_mm']:.1f} mm, "
        f"minimum clearance {m['min_clearance_mm']:.2f} mm for the constant-curvature model, "
        f"{'collision-free' if m['collision_free'] else 'NOT collision-free'}, {m['time_s']:.1f} s "
        "(`plan_case3.json`, `plan_case3.png`).",
        f"2. **Closed loop** on the simulated friction robot at 25 Hz, UKF shape estimate + MPC/SQP refiner: "
        f"**{s.result}**, {s.cycles} cycles, obstacles intruded: {intruded}; minimum true clearance "
        f"{s.min_true_clearance_mm:.2f} mm (estimated {s.min_est_clearance_mm:.2f} mm); "
        f"final tip error {s.final_tip_error_mm:.2f} mm; "
        f"compute per cycle {s.compute_ms_mean:.2f} ms mean, "
        f"{s.compute_ms_p99:.2f} ms p99 of the 40 ms period (`run_case3.csv`, `run_case3.png`, "
        "`run_case3_paths.png`).",
        "3. **Interactive view** of the run (planned, estimated and true body with a time slider; opens "
        "offline in a browser): `run_case3.html`.",
        "",
        "Compare the plan without refinement: `tdcr-planner run --plan plan_case3.json --refiner none "
        "--log open.csv`.",
        "",
    ]))
    print(f"wrote {out / 'run_case3.csv'}, {out / 'run_case3.png'}, {out / 'run_case3_paths.png'}, "
          f"{out / 'run_case3.html'} and {out / 'SUMMARY.md'}: hybrid loop {s.result}, min true clearance "
          f"{s.min_true_clearance_mm:.2f} mm, final tip error {s.final_tip_error_mm:.2f} mm")
    return EXIT_COLLIDED if res.collided else plan_code


def _preset_words(preset: object) -> str:
    """How SUMMARY.md names the preset a plan was made with (the paper's Table 1 only for ``paper``)."""
    return "the paper's Table 1 settings" if preset == "paper" else f"the {preset} preset"
