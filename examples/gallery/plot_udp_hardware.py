"""
Connect hardware over UDP, with ``sim-server`` standing in
==========================================================

A real robot speaks the UDP protocol of :doc:`/PROTOCOL`: the controller sends a command
(the actuation, mm) every 40 ms and the robot answers with its encoders and the tracked tip
pose. ``tdcr-planner sim-server`` is a simulated robot behind that same protocol, in real time,
so the whole path to hardware can be tried on one machine: here it runs as a separate process,
and :func:`tdcr_planner.simulate` drives it through ``link="udp://HOST:PORT"``.

No ground truth travels over the protocol, so the run's own true clearance is unknown, as on a
real robot; the server's ``--report`` says what its simulated body did. The motion is the
full plan in real time (about 9 s); the plan's search has a 2 s budget.
"""

import json
import select
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import tdcr_planner as tp
from tdcr_planner.io.runlog import read_run_log
from tdcr_planner.pipeline import open_link

folder = Path(tempfile.mkdtemp())
robot, scene = tp.load_robot(), tp.load_scene("case3")
plan = tp.plan(robot, scene, rng=0, time_budget_s=2.0)

# %%
# Start the stand-in robot
# ------------------------
# ``--port 0`` takes any free port and prints it; ``--report`` writes what its body did.
server = subprocess.Popen(
    [sys.executable, "-m", "tdcr_planner.cli", "sim-server", "--scene", "case3", "--port", "0",
     "--seed", "2", "--watchdog-s", "2", "--max-seconds", "120", "--report", str(folder / "server.json")],
    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
ready, _, _ = select.select([server.stdout], [], [], 60.0)
if not ready:
    server.kill()
    raise RuntimeError("sim-server did not start within 60 s")
line = server.stdout.readline()
print(line.strip())
url = line.split()[3]  # "sim-server listening on udp://127.0.0.1:PORT"

# %%
# Run the plan over the link
# --------------------------
# :func:`~tdcr_planner.pipeline.open_link` opens it at the plan's start with the link's own
# options: here the client tolerates up to 50 missing feedback periods (2 s) before it stops
# the run, so that a busy build machine does not end it (the default is 10).
try:
    link = open_link(url, plan, max_missing=50)
    run = tp.simulate(plan, link=link, refiner="mpc", log=folder / "run.csv")
finally:
    server.send_signal(signal.SIGINT)
    server.communicate(timeout=30)
summary = run.summary()
print(f"result: {summary.result} after {summary.cycles} cycles; estimated minimum clearance "
      f"{summary.min_est_clearance_mm:.2f} mm; achieved rate {summary.achieved_rate_hz:.1f} Hz")
report = json.loads((folder / "server.json").read_text())
print(f"server: true minimum clearance {report['min_true_clearance_mm']:.2f} mm, "
      f"obstacles intruded: {report['intruded_obstacles'] or 'none'}")

# %%
# The log of a UDP run has the same columns as a simulated one; the ``true_*`` ones are empty.
log = read_run_log(folder / "run.csv")
fig, ax = plt.subplots(figsize=(7, 3.5))
ax.plot(log["t"], log["est_min_clearance_mm"], label="estimated (UKF)")
ax.axhline(scene.clearance, color="tab:orange", ls=":", label=f"required {scene.clearance:g} mm")
ax.set_xlabel("t (s)")
ax.set_ylabel("minimum gap (mm)")
ax.set_title(f"Over UDP against sim-server: {summary.result}; "
             f"true clearance (server) {report['min_true_clearance_mm']:.2f} mm")
ax.legend(fontsize=8)
print("true columns all empty:", bool(np.all(np.isnan(log["true_min_clearance_mm"]))))
plt.show()
