"""Plan quality of CoDE in the paper's Table 1 settings against two of our options, on case1-3.

For each built-in scene and seeds 0-2: whole ``plan()`` calls with Table 1
(F = 1, N = 6 key frames), with F = 0.5 (``--mutation 0.5``), and with N = 4
key frames (``--key-frames 4``), everything else Table 1, the same budget; and
the default preset (its own settings and time budget).
Prints one JSON line with the means of the plan metrics of each (tip path
length mm, curvature std gamma 1/mm, fitness) and how many plans were
collision-free. (Fitness is comparable between settings of equal N only: the
eq. 20 turning and uniformity terms sum over the key frames.)
"""

from __future__ import annotations

import json

import numpy as np

from tdcr_planner.model.robot import Robot
from tdcr_planner.planning.planner import plan
from tdcr_planner.world.scene import load_scene

SCENES = ("case1", "case2", "case3")
SEEDS = range(3)
#: plan() options of each setting compared.
SETTINGS = {"table1": {"preset": "paper"}, "f05": {"preset": "paper", "mutation": 0.5},
            "key_frames_4": {"preset": "paper", "key_frames": 4}, "default": {"preset": "default"}}


def main() -> None:
    robot = Robot.default()
    out = {"bench": "plan_settings", "seeds": len(SEEDS)}
    for name, options in SETTINGS.items():
        out[name] = {"options": options}
        for case in SCENES:
            scene = load_scene(case)
            m = [plan(robot, scene, "code", rng=seed, **options).metrics for seed in SEEDS]
            out[name][case] = {
                "tip_path_length_mm": round(float(np.mean([x["tip_path_length_mm"] for x in m])), 1),
                "curvature_std": round(float(np.mean([x["curvature_std"] for x in m])), 4),
                "fitness": round(float(np.mean([x["fitness"] for x in m])), 1),
                "collision_free": sum(bool(x["collision_free"]) for x in m),
                "mean_time_s": round(float(np.mean([x["time_s"] for x in m])), 2)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
