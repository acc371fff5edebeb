"""``tdcr-planner demo``: a first look at what the library does, written to one folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..cli import CliError, add_robot_option, load_robot
from ..io import write_json


def register(sub) -> None:
    p = sub.add_parser("demo", help="solve the paper's test points, plan case3 with CoDE, draw both")
    p.add_argument("--out", type=Path, default=Path("demo-out"), help="output folder")
    add_robot_option(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ..robot import PAPER_GOAL, PAPER_START
    from ..viz.robot3d import draw_frames, draw_robot, new_axes, plt, set_equal_aspect

    robot = load_robot(args.robot)
    targets = np.stack([PAPER_START, PAPER_GOAL])
    res = robot.inverse(targets)
    if not res.success.all():
        raise CliError(f"demo: the paper's test points are not reachable: {res.message}", 3)
    args.out.mkdir(parents=True, exist_ok=True)
    fig, ax = new_axes()
    for q, name, c in zip(res.q, ("P_ST", "P_ED"), ("C0", "C1"), strict=True):
        draw_robot(ax, robot, q, color=c, label=f"{name} {np.round(robot.tip_position(q), 1)}")
        draw_frames(ax, robot, q)
    set_equal_aspect(ax, np.concatenate([robot.backbone(res.q).reshape(-1, 3), [[0, 0, 0]]]))
    ax.legend(loc="upper left")
    ax.set_title("Least-bending IK of the paper's test points")
    png = args.out / "ik_test_points.png"
    fig.savefig(png, dpi=120)
    plt.close(fig)
    write_json(args.out / "ik_test_points.json",
               {"targets_mm": targets, "q": res.q, "residual_mm": res.residual_mm})
    print(f"wrote {png} and {args.out / 'ik_test_points.json'}")
    return _plan_case3(robot, args.out)


def _plan_case3(robot, out: Path) -> int:
    """Plan the cluttered built-in scene with CoDE (Table 1 settings, seed 0); plan file and figure."""
    from ..planning.planner import plan
    from ..scene import load_scene
    from ..viz.plan_plots import plot_plan
    from .reproduce import progress_printer

    result = plan(robot, load_scene("case3"), "code", rng=0, progress=progress_printer("demo: CoDE case3"))
    result.save(out / "plan_case3.json")
    plot_plan(result, out / "plan_case3.png")
    m = result.metrics
    state = "collision-free" if m["collision_free"] else "NOT collision-free"
    print(f"wrote {out / 'plan_case3.json'} and {out / 'plan_case3.png'}: CoDE on case3, fitness "
          f"{m['fitness']:.1f}, tip path {m['tip_path_length_mm']:.1f} mm, min clearance "
          f"{m['min_clearance_mm']:.2f} mm, {state}, {m['time_s']:.1f} s")
    return 0 if m["collision_free"] else 3
