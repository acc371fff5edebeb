"""The interactive page renders in headless Chromium with no console errors; the GIF is written."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess

import numpy as np
import pytest
from PIL import Image

from helpers import one_line_error, run_cli
from tdcr_planner import Robot
from tdcr_planner.cli import main
from tdcr_planner.planning.endpoints import endpoints
from tdcr_planner.planning.plan import Plan
from tdcr_planner.world.scene import load_scene

# Records every console error and uncaught exception of the page into the DOM, so that
# --dump-dom shows them; inserted first in <head> of a copy of the page under test.
TRAP = """<script>
window.__errors = [];
window.addEventListener('error', e => window.__errors.push('uncaught: ' + e.message));
const __origError = console.error;
console.error = (...a) => { window.__errors.push('console.error: ' + a.join(' ')); __origError(...a); };
window.addEventListener('load', () => setTimeout(() => {
  const d = document.createElement('pre'); d.id = '__errors';
  d.textContent = JSON.stringify(window.__errors); document.body.appendChild(d);
}, 1500));
</script>"""


# Writes the boxes (left, top, right, bottom; px) of the page's controls into the DOM, for --dump-dom.
LAYOUT = """<script>
window.addEventListener('load', () => setTimeout(() => {
  const box = el => { const r = el.getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; };
  const out = {viewport: [0, 0, window.innerWidth, window.innerHeight]};
  document.querySelectorAll('g.updatemenu-button')
    .forEach(el => { out['button ' + el.textContent] = box(el); });
  for (const [name, sel] of [['time label', 'g.slider-group > text.slider-label'],
                             ['slider', 'rect.slider-rail-rect'], ['legend', 'g.legend'],
                             ['title', 'g.g-gtitle'], ['scene', 'div.gl-container > div']]) {
    const el = document.querySelector(sel);
    if (el) out[name] = box(el);
  }
  const d = document.createElement('pre'); d.id = '__layout';
  d.textContent = JSON.stringify(out); document.body.appendChild(d);
}, 1500));
</script>"""


@pytest.fixture(scope="module")
def chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: `make test` installs Debian's chromium package")
        pytest.skip("chromium not installed (make test installs it)")
    return exe


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):

    robot, scene = Robot.default(), load_scene("case2")
    q0, goal = endpoints(robot, scene)
    q = np.linspace(q0, robot.inverse(goal).q, 30)
    path = tmp_path_factory.mktemp("view") / "plan.json"
    Plan.build("linear", 0, robot, scene, q[[0, -1]], q, fitness=0.0, time_s=0.0, evaluations=0).save(path)
    return path


def render(chromium, html_path, tmp_path, script: str = TRAP, size: tuple[int, int] = (1280, 900)) -> str:
    page = html_path.read_text()
    trapped = tmp_path / "trapped.html"
    trapped.write_text(page.replace("<head>", "<head>" + script, 1))
    proc = subprocess.run(
        [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}",
         f"--window-size={size[0]},{size[1]}", "--virtual-time-budget=8000", "--dump-dom", trapped.as_uri()],
        capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_plan_page_renders_offline_without_console_errors(chromium, plan_file, tmp_path, capsys):
    out = tmp_path / "view.html"
    assert main(["view", str(plan_file), "--out", str(out), "--max-frames", "20"]) == 0
    html = out.read_text()
    # Self-contained: plotly.js is inside, nothing is fetched from the network.
    assert not re.search(r"<script[^>]+src=[\"']https?:", html)
    assert "Plotly.newPlot" in html or "Plotly.newPlot".lower() in html.lower()
    dom = render(chromium, out, tmp_path)
    assert 'class="gl-container"' in dom and "<canvas" in dom  # the 3D scene was drawn
    errors = re.search(r'<pre id="__errors">(.*?)</pre>', dom, re.S)
    assert errors is not None, "the page never finished loading"
    assert errors.group(1) == "[]"
    for name in ("planned body", "planned tip path", "planned mid path"):
        assert name in dom
    assert "slider" in dom  # the time slider is there


def test_animate_plan_writes_a_gif(plan_file, tmp_path, capsys):
    out = tmp_path / "run.gif"
    assert main(["animate", str(plan_file), "--out", str(out), "--max-frames", "6"]) == 0
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 6


@pytest.mark.parametrize("cmd, suffix, extra", [("view", "html", {}), ("animate", "gif", {"fps": 15})])
def test_view_and_animate_json_say_what_they_wrote(plan_file, tmp_path, capsys, cmd, suffix, extra):
    out = tmp_path / f"a.{suffix}"
    code, text, _ = run_cli(capsys, cmd, plan_file, "--out", out, "--max-frames", "3")
    assert code == 0 and text == f"wrote {out}\n"  # without --json: the line as before
    code, text, _ = run_cli(capsys, cmd, plan_file, "--out", out, "--max-frames", "3", "--json")
    assert code == 0 and json.loads(text) == {"wrote": [str(out)], "input": str(plan_file), "kind": "plan",
                                              "max_frames": 3, **extra}


def test_view_refuses_unknown_inputs(tmp_path, capsys):
    bad = tmp_path / "x.txt"
    bad.write_text("hi")
    assert main(["view", str(bad), "--out", str(tmp_path / "v.html")]) == 2
    assert "view takes a plan (.json) or a run log (.csv)" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "none.json"), "--out", str(tmp_path / "v.html")]) == 2
    assert not (tmp_path / "v.html").exists()


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    from pathlib import Path

    plan = Path(__file__).parent / "data" / "case3_plan_seed1.json"
    log = tmp_path_factory.mktemp("run") / "run.csv"
    assert main(["run", "--plan", str(plan), "--log", str(log), "--hold", "0.2"]) == 0
    return log


def test_run_page_shows_planned_estimated_and_true_shapes(chromium, run_file, tmp_path, capsys):
    out = tmp_path / "run.html"
    assert main(["view", str(run_file), "--out", str(out), "--max-frames", "15"]) == 0
    dom = render(chromium, out, tmp_path)
    assert 'class="gl-container"' in dom
    assert re.search(r'<pre id="__errors">(.*?)</pre>', dom, re.S).group(1) == "[]"
    for name in ("planned body", "estimated body (UKF)", "true body (simulation)", "planned tip path",
                 "true tip path", "min true clearance"):
        assert name in dom


def test_run_view_without_meta_uses_the_default_robot(run_file, tmp_path, capsys):
    import shutil as sh

    lone = tmp_path / "lone.csv"
    sh.copy(run_file, lone)
    from tdcr_planner.viz.views import view_data

    data = view_data(lone)
    assert "no .meta.json" in data.title and len(data.obstacles) == 0
    with_meta = view_data(run_file)
    assert len(with_meta.obstacles) == 5 and len(with_meta.shapes) == 4
    # The logged true body and the estimate agree to a few mm on a safe run.
    est, true = with_meta.shapes[2].points, with_meta.shapes[3].points
    assert np.nanmax(np.linalg.norm(est - true, axis=-1)) < 10.0


def test_animate_run_writes_a_gif(run_file, tmp_path, capsys):
    out = tmp_path / "run.gif"
    assert main(["animate", str(run_file), "--out", str(out), "--max-frames", "5"]) == 0
    with Image.open(out) as im:
        assert im.n_frames == 5


def test_view_and_animate_refuse_an_output_folder_in_one_line(tmp_path, capsys, plan_dict):
    path = tmp_path / "p.json"
    path.write_text(json.dumps(plan_dict))
    (tmp_path / "folder").mkdir()
    for cmd in ("view", "animate"):
        code, _, err = run_cli(capsys, cmd, path, "--out", tmp_path / "folder")
        assert code == 2
        one_line_error(err, "folder", "is a folder")
        assert ".tmp" not in err and ".gif" not in err  # no temporary file names


def _overlap(a, b) -> bool:
    """Whether two boxes (left, top, right, bottom) overlap (touching edges do not)."""
    return min(a[2], b[2]) - max(a[0], b[0]) > 0 and min(a[3], b[3]) - max(a[1], b[1]) > 0


@pytest.mark.parametrize("size", [(1280, 900), (800, 600)])
def test_the_viewer_controls_do_not_overlap(chromium, run_file, tmp_path, capsys, size):
    out = tmp_path / "run.html"
    assert main(["view", str(run_file), "--out", str(out), "--max-frames", "15"]) == 0
    found = re.search(r'<pre id="__layout">(.*?)</pre>', render(chromium, out, tmp_path, LAYOUT, size), re.S)
    assert found is not None, "the page never finished loading"
    boxes = json.loads(found.group(1))
    viewport, scene = boxes.pop("viewport"), boxes.pop("scene")
    assert {"button Play", "button Pause", "time label", "slider", "legend", "title"} <= set(boxes)
    names = sorted(boxes)
    for i, a in enumerate(names):
        box = boxes[a]
        assert box[0] >= viewport[0] and box[2] <= viewport[2] and box[3] <= viewport[3], f"{a} is cut off"
        for b in names[i + 1:]:
            assert not _overlap(box, boxes[b]), f"{a} {box} overlaps {b} {boxes[b]}"
        if a != "legend":  # the legend sits in the scene's corner, by design; the controls sit below it
            assert not _overlap(box, scene), f"{a} {box} overlaps the 3D scene {scene}"
    assert '"suffix":" s"' in out.read_text()  # the slider says what it moves through: seconds


def _moving_meta(run_file, tmp_path):
    """A copy of the run whose scene's first obstacle moves 10 mm/s along x from t = 0."""
    import shutil as sh

    from tdcr_planner.io.runlog import meta_path
    from tdcr_planner.world.motion import LinearMotion
    from tdcr_planner.world.scene import Scene

    log = tmp_path / "moving.csv"
    sh.copy(run_file, log)
    meta = json.loads(meta_path(run_file).read_text())
    scene = Scene.from_dict(meta["scene"])
    moved = dataclasses.replace(scene.obstacles[0], motion=LinearMotion(np.array([10.0, 0.0, 0.0])))
    meta["scene"] = dataclasses.replace(scene, obstacles=(moved, *scene.obstacles[1:])).to_dict()
    meta_path(log).write_text(json.dumps(meta))
    return log


def test_a_run_view_moves_the_obstacles_on_the_runs_clock(run_file, tmp_path, capsys):
    from tdcr_planner.viz.interactive import figure
    from tdcr_planner.viz.views import view_data

    data = view_data(_moving_meta(run_file, tmp_path))
    assert data.obstacles[0].motion is not None and data.obstacles[1].motion is None
    fig = figure(data, max_frames=4)
    centre = data.obstacles[0].position
    # 4 still obstacles drawn once; the moving one is a trace of every frame, 10 mm/s times the log's t
    # (from 0: the settling rows before the first motion command have t < 0).
    assert data.times[0] < 0
    assert sum(1 for tr in fig.data if tr.type == "mesh3d") == 5
    steps = np.unique(np.linspace(0, len(data.times) - 1, 4).round().astype(int))
    for frame, i in zip(fig.frames, steps, strict=True):
        meshes = [tr for tr in frame.data if tr.type == "mesh3d"]
        assert len(meshes) == 1
        x = np.asarray(meshes[0].x)
        assert 0.5 * (x.min() + x.max()) == pytest.approx(centre[0] + 10.0 * max(data.times[i], 0.0), abs=0.2)


def test_a_gif_of_a_run_moves_the_obstacles(run_file, tmp_path, capsys, monkeypatch):
    import tdcr_planner.viz.animate as animate

    seen = []
    monkeypatch.setattr(animate, "move_obstacle", lambda drawn, ob, offset: seen.append(np.array(offset)))
    log = _moving_meta(run_file, tmp_path)
    out = tmp_path / "moving.gif"
    assert main(["animate", str(log), "--out", str(out), "--max-frames", "4"]) == 0
    assert len(seen) >= 4 and seen[-1][0] > seen[0][0] and np.allclose(np.array(seen)[:, 1:], 0.0)


def test_a_plan_view_draws_moving_obstacles_at_t0(plan_file):
    from tdcr_planner.viz.views import plan_view
    from tdcr_planner.world.motion import PeriodicMotion

    plan = Plan.load(plan_file)
    ob = dataclasses.replace(plan.scene.obstacles[0],
                             motion=PeriodicMotion(np.array([0.0, 0.0, 20.0]), 2.0, phase_deg=90.0))
    moving = dataclasses.replace(plan, scene=dataclasses.replace(plan.scene, obstacles=(ob,)))
    data = plan_view(moving)
    assert data.obstacles[0].motion is None
    np.testing.assert_allclose(data.obstacles[0].position, ob.position + [0.0, 0.0, 20.0])
