"""
A campaign on a local Dask cluster
==================================

:func:`tdcr_planner.run_campaign` plans many scenes with many methods and seeds, on an
:class:`~tdcr_planner.campaign.engine.Engine`: in this process (``workers=1``), on a local Dask
cluster of worker processes (``workers=N``), or on a running Dask scheduler
(``scheduler="tcp://HOST:PORT"``, for many machines). Every run goes into an SQLite database
in OMPL's benchmark schema, the one ``tdcr-planner benchmark`` writes, so a killed campaign
resumes (``resume=True``).

To keep the build fast: 2 worker processes, 2 generated ``sparse`` scenes, 2 seeds, CoDE and
DE, 1 s per search.
"""

import tempfile
from pathlib import Path

import dask
import matplotlib.pyplot as plt

import tdcr_planner as tp
from tdcr_planner.campaign.database import ResultsDB
from tdcr_planner.campaign.engine import Engine
from tdcr_planner.campaign.generator import generate_scenes
from tdcr_planner.campaign.spec import parse_methods
from tdcr_planner.campaign.summary import markdown_summary, summarise

# Dask starts its workers by "spawn", which runs the calling script again in each of them: a
# script guards its campaign with ``if __name__ == "__main__":``. This page, being run cell by
# cell, forks them instead.
dask.config.set({"distributed.worker.multiprocessing-method": "fork"})

robot = tp.load_robot()
scenes = generate_scenes(robot, "sparse", 2, rng=0)
methods = parse_methods("code,de")  # what --methods takes; options as "code:maxiter=50"
db = Path(tempfile.mkdtemp()) / "campaign.db"

# %%
# Run it
# ------
result = tp.run_campaign(robot, scenes, methods, db, runs=2, time_budget_s=1.0, engine=Engine(workers=2))
print(f"{result.ran} runs in {result.wall_s:.1f} s, {result.failed} not a success")

# %%
# Read the database
# -----------------
with ResultsDB(db) as results:
    rows = results.rows()
print(markdown_summary(summarise(rows)))

fig, ax = plt.subplots(figsize=(6, 3.5))
names = list(dict.fromkeys(r["planner"] for r in rows))
for j, name in enumerate(names):
    lengths = [r["solution_length"] for r in rows if r["planner"] == name and r["solved"]]
    ax.scatter([j] * len(lengths), lengths, label=name)
ax.set_xticks(range(len(names)), names)
ax.set_ylabel("tip path length (mm)")
ax.set_title("Solved runs per method (2 scenes x 2 seeds)")
plt.show()
