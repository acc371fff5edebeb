"""Success benchmark: every planning method on generated scene families, judged independently.

Scenes come from :func:`tdcr_planner.campaign.generator.generate_scenes` (feasible by
construction: each stores a motion certified to keep 5 mm more than the
clearance). Every method plans every scene from the same seed; a run
*succeeds* when its plan is ``ok``: certified collision-free
(``metrics.collision_free``), ending within 0.5 mm of the goal, and (for the
OMPL methods) not rejected by the method's own verdict. A *false claim* is a plan that says it is
collision-free but that an independent dense check finds closer than the
clearance: its own constant-curvature kinematics (scipy rotations, not the
package's series), the actuation-linear motion between samples cut into steps
of at most 0.5 mm of body motion, the backbone as a polyline of 40 points per
segment plus the rigid link and tip, and the exact distance of each sphere
centre to that polyline (the chords sit at most 0.01 mm inside the arcs).

One JSON line per method: success rate, false-claim rate, median tip path,
median gamma, median and p90 wall time, per family and over all scenes, and
the share of the wall time spent certifying. Each family has its own seed.

    python benchmarks/bench_success.py [--count 50] [--families sparse,dense]
        [--methods default,paper,de,rrtstar,...] [--budget 5] [--budgets 5,10,20,40]
        [--workers 2] [--seed 0]

(``--budgets``: every OMPL method at each budget, one line per method and
budget: its success vs time budget curve.)

(``--methods all`` runs every entry of ``METHODS``; ``rrtstar-paper`` is the
paper's RRT* that ``reproduce table3`` runs, ``rrtstar`` the tuned default.)
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one process per core
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from tdcr_planner import Robot  # noqa: E402
from tdcr_planner.campaign.generator import generate_scenes  # noqa: E402
from tdcr_planner.experiments.table3 import PAPER_RRTSTAR  # noqa: E402
from tdcr_planner.planning.planner import plan  # noqa: E402

#: label -> (method, options); the OMPL planners get the default planner's time budget.
METHODS = {
    "default": ("code", {}),
    "paper": ("code", {"preset": "paper"}),
    "de": ("de", {"preset": "paper"}),
    "rrtstar": ("rrtstar", {"budget": True}),
    "rrtstar-paper": ("rrtstar", {"budget": True, **PAPER_RRTSTAR}),  # Table 3's: untuned, no final connect
    "informedrrtstar": ("informedrrtstar", {"budget": True}),
    "sorrtstar": ("sorrtstar", {"budget": True}),
    "bitstar": ("bitstar", {"budget": True}),
    "prmstar": ("prmstar", {"budget": True}),
    "fmt": ("fmt", {"budget": True}),
    "bfmt": ("bfmt", {"budget": True}),
    "aorrtc": ("aorrtc", {"budget": True}),
    "cspace-rrtstar": ("cspace-rrtstar", {"budget": True}),
    "cspace-rrtconnect": ("cspace-rrtconnect", {"budget": True}),
    "cspace-bitstar": ("cspace-bitstar", {"budget": True}),
}
STEP_MM = 0.5
POINTS = 40


def _rot(theta: float, phi: float) -> np.ndarray:
    """Rot_z(phi) Rot_y(theta) Rot_z(-phi), by scipy."""
    return Rotation.from_euler("ZYZ", [phi, theta, -phi]).as_matrix()


def _arc(theta: float, phi: float, length: float, c: np.ndarray) -> np.ndarray:
    """Points (n, 3) at fractions c of a constant-curvature arc, in its base frame."""
    if theta < 1e-9:
        return np.outer(c * length, [0.0, 0.0, 1.0])
    r = length / theta
    radial = r * (1.0 - np.cos(c * theta))
    return np.column_stack([radial * np.cos(phi), radial * np.sin(phi), r * np.sin(c * theta)])


def independent_body(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Backbone points (m, 3) of one configuration by an independent model (no package kinematics)."""
    th1, ph1, th2, ph2, z = q
    g = robot.to_dict()["geometry"]
    c = np.linspace(0.0, 1.0, POINTS)
    base = np.array([0.0, 0.0, g["base_length"] + z])
    R1 = _rot(th1, ph1)
    seg1 = base + _arc(th1, ph1, g["segment1_length"], c)
    link_end = seg1[-1] + R1 @ [0.0, 0.0, g["link_length"]]
    seg2 = link_end + _arc(th2, ph2, g["segment2_length"], c) @ R1.T
    R12 = R1 @ _rot(th2, ph2)
    tip = seg2[-1] + R12 @ [0.0, 0.0, g["tip_length"]]
    return np.vstack([seg1, link_end, seg2, tip])


def polyline_gap(points: np.ndarray, centers: np.ndarray, radii: np.ndarray, body_radius: float) -> float:
    """Smallest gap (mm) between spheres and the capsule chain around a polyline (m, 3), directly."""
    a, b = points[:-1], points[1:]
    ab = b - a
    rel = centers[:, None, :] - a  # (K, m-1, 3)
    ab2 = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.divide(np.einsum("kij,ij->ki", rel, ab), ab2, out=np.zeros(rel.shape[:2]),
                          where=ab2 > 0), 0.0, 1.0)
    d = np.linalg.norm(rel - t[..., None] * ab, axis=-1).min(axis=1)
    return float(np.min(d - radii) - body_radius)


def dense_check(robot: Robot, scene, configurations) -> float:
    """Smallest gap (mm) along the actuation-linear motion, steps of <= STEP_MM of body motion."""
    if scene.n_obstacles == 0:
        return float("inf")
    w = robot.to_actuation(configurations)  # the controller interpolates these linearly
    if not np.all(np.isfinite(w)):
        return float("-inf")
    bodies = [independent_body(robot, q) for q in robot.to_configuration(w)]
    gaps = []
    for i in range(len(w) - 1):
        ts = np.array([0.0, 1.0])
        pts = [bodies[i], bodies[i + 1]]
        while True:  # halve every step still moving a body point more than STEP_MM
            move = [np.max(np.linalg.norm(b - a, axis=1)) for a, b in zip(pts[:-1], pts[1:], strict=True)]
            if max(move) <= STEP_MM:
                break
            new_t, new_p = [ts[0]], [pts[0]]
            for k, m in enumerate(move):
                if m > STEP_MM:
                    t = 0.5 * (ts[k] + ts[k + 1])
                    new_t.append(t)
                    q = robot.to_configuration(w[i] + t * (w[i + 1] - w[i]))
                    new_p.append(independent_body(robot, q))
                new_t.append(ts[k + 1])
                new_p.append(pts[k + 1])
            ts, pts = np.array(new_t), new_p
        gaps += [polyline_gap(p, scene.centers, scene.radii, 0.5 * robot.outer_diameter) for p in pts]
    if len(bodies) == 1:
        gaps.append(polyline_gap(bodies[0], scene.centers, scene.radii, 0.5 * robot.outer_diameter))
    return min(gaps)


def _one(job):
    label, method, options, scene, seed, budget = job
    robot = Robot.default()
    opts = {k: v for k, v in options.items() if k != "budget"}
    if options.get("budget"):
        opts["time_budget_s"] = budget
    t0 = time.perf_counter()
    p = plan(robot, scene, method, rng=seed, **opts)
    wall = time.perf_counter() - t0
    m = p.metrics
    ok = p.ok
    dense = dense_check(robot, scene, p.configurations)
    return {"label": label, "scene": scene.name, "ok": ok, "claimed": bool(m["collision_free"]),
            "false_claim": bool(m["collision_free"] and dense < scene.clearance), "dense_min_mm": dense,
            "certified_mm": m["min_clearance_mm"], "length": m["tip_path_length_mm"],
            "gamma": m["curvature_std"], "wall_s": wall,
            # Every certification inside the planner (attempts, repairs), else the final one.
            "certify_s": float(p.info.get("certify_s",
                                          0.0 if p.certificate is None else p.certificate.time_s))}


def _summary(rows: list[dict]) -> dict:
    if not rows:
        return {}
    ok = [r for r in rows if r["ok"]]
    wall = np.array([r["wall_s"] for r in rows])
    out = {"scenes": len(rows), "success_rate": len(ok) / len(rows),
           "false_claim_rate": sum(r["false_claim"] for r in rows) / max(sum(r["claimed"] for r in rows), 1),
           "false_claims": sum(r["false_claim"] for r in rows),
           "median_tip_path_mm": float(np.median([r["length"] for r in ok])) if ok else None,
           "median_gamma_per_mm": float(np.median([r["gamma"] for r in ok])) if ok else None,
           "median_wall_s": float(np.median(wall)), "p90_wall_s": float(np.percentile(wall, 90))}
    out["certify_share_of_wall"] = float(sum(r["certify_s"] for r in rows) / wall.sum())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=50)
    ap.add_argument("--families", default="sparse,dense")
    ap.add_argument("--methods", default="default,paper,de,rrtstar")
    ap.add_argument("--budget", type=float, default=5.0, help="wall time of the OMPL methods, s")
    ap.add_argument("--budgets", default=None,
                    help="comma-separated budgets, s: the OMPL methods run at each (overrides --budget)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    robot = Robot.default()
    families = args.families.split(",")
    scenes = {f: generate_scenes(robot, f, args.count, rng=[args.seed, k]) for k, f in enumerate(families)}
    labels = list(METHODS) if args.methods == "all" else args.methods.split(",")
    unknown = [m for m in labels if m not in METHODS]
    if unknown:
        ap.error(f"unknown method {unknown[0]!r} (valid: {', '.join(METHODS)}, all)")
    budgets = [float(b) for b in args.budgets.split(",")] if args.budgets else [args.budget]
    runs = [(label, budget if METHODS[label][1].get("budget") else None) for label in labels
            for budget in (budgets if METHODS[label][1].get("budget") else budgets[:1])]
    jobs = [(label, *METHODS[label], scene, k, budget)
            for label, budget in runs for f in families for k, scene in enumerate(scenes[f])]
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(_one, jobs))
    for (label, budget), start in zip(runs, range(0, len(rows), len(jobs) // len(runs)), strict=True):
        mine = rows[start:start + len(jobs) // len(runs)]
        by_family = {f: _summary([r for r in mine if r["scene"].startswith(f)]) for f in families}
        line = {"benchmark": "success", "method": label, "scenes_per_family": args.count,
                "seed": args.seed, "budget_s": budget, "workers": args.workers, "all": _summary(mine),
                **by_family}
        print(json.dumps(line))


if __name__ == "__main__":
    main()
