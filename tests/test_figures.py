"""What the PNG figures say: one legend entry per thing, labelled axes and markers, plain numbers, titles."""

from __future__ import annotations

import re

import numpy as np
import pytest

from tdcr_planner import Robot
from tdcr_planner.experiments import table4
from tdcr_planner.planning.endpoints import endpoints
from tdcr_planner.planning.plan import Plan
from tdcr_planner.viz import palette, plan_plots, run_plots
from tdcr_planner.viz.interactive import figure
from tdcr_planner.viz.views import plan_view
from tdcr_planner.world.scene import load_scene

#: numpy's formatting where a reader expects a number: np.float64(...), array brackets, long decimals.
NUMPY_TEXT = re.compile(r"np\.|float64|array\(|\[ *-?\d|\d\.\d{5,}")


@pytest.fixture
def saved(monkeypatch):
    """The figures the plotting functions save, kept open instead (module -> list of figures)."""
    figures = []

    def keep(fig, path, dpi=110, tight=True):
        figures.append(fig)
        return path

    for module in (plan_plots, run_plots):
        monkeypatch.setattr(module, "save_figure", keep)
    import tdcr_planner.viz.figures as figs

    monkeypatch.setattr(figs, "save_figure", keep)
    return figures


def _plan(method: str = "code", info: dict | None = None) -> Plan:
    robot, scene = Robot.default(), load_scene("case3")
    q0, goal = endpoints(robot, scene)
    q = np.linspace(q0, robot.inverse(goal).q, 20)
    return Plan.build(method, 0, robot, scene, q[[0, 10, -1]], q, fitness=0.0, time_s=0.0, evaluations=0,
                      info=info)


def _legend_texts(ax) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


@pytest.mark.parametrize(("method", "info", "markers"), [("code", {}, "key frames (tip)"),
                                                         ("rrtstar", {"ompl_planner": "RRTstar"},
                                                          "waypoints (tip)")])
def test_plan_figure_names_each_thing_once(saved, tmp_path, method, info, markers):
    plan_plots.plot_plan(_plan(method, info), tmp_path / "p.png")
    ax = saved[0].axes[0]
    labels = _legend_texts(ax)
    assert len(labels) == len(set(labels)), labels  # one "goal", not the goal pose and the marker
    assert {"start pose", "final pose", "goal", markers} <= set(labels)
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x (mm)", "y (mm)", "z (mm)")
    assert not any(NUMPY_TEXT.search(t) for t in labels + [ax.get_title()])


def test_the_stem_is_clipped_to_the_axes_box(saved, tmp_path):
    plan_plots.plot_plan(_plan(), tmp_path / "p.png")
    ax = saved[0].axes[0]
    stems = [ln for ln in ax.get_lines() if ln.get_color() == palette.STEM]
    assert stems and all(ln._axlim_clip for ln in stems)
    z = stems[0].get_data_3d()[2]
    assert z.min() == 0.0 and len(z) > 10  # from the base frame's origin, in points that can be hidden
    assert ax.get_zlim()[0] > 0.0  # ...which lies below the box: the points there are not drawn


def test_obstacles_have_one_colour_in_pngs_and_pages(saved, tmp_path):
    from matplotlib.colors import rgb_to_hsv, to_rgb

    plan = _plan()
    plan_plots.plot_plan(plan, tmp_path / "p.png")
    # Shading darkens a surface's faces, it keeps their hue: each obstacle is the palette's red.
    hue = rgb_to_hsv(to_rgb(palette.OBSTACLE))[0]
    faces = [c.get_facecolor()[:, :3] for c in saved[0].axes[0].collections if c.get_gid() == "obstacle"]
    assert len(faces) == 5
    for f in faces:
        gap = np.abs(rgb_to_hsv(f)[:, 0] - hue)
        assert np.all(np.minimum(gap, 1 - gap) < 0.02)
    meshes = [t for t in figure(plan_view(plan), max_frames=3).data if t.type == "mesh3d"]
    assert len(meshes) == 5 and {m.color for m in meshes} == {palette.OBSTACLE}


def test_plan_figure_shows_projections_the_gap_along_the_path_and_a_time_bar(saved, tmp_path):
    from matplotlib.collections import PatchCollection

    from tdcr_planner.planning.timing import sample_times

    plan = _plan()
    plan_plots.plot_plan(plan, tmp_path / "p.png")
    fig = saved[0]
    bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert len(bars) == 1 and bars[0].get_ylabel() == "planned time of the pose (s)"
    assert bars[0].get_ylim()[1] == pytest.approx(sample_times(plan)[-1])
    flat = [ax for ax in fig.axes if ax.name == "rectilinear" and ax not in bars]
    projections = {ax.get_title(): ax for ax in flat if ax.get_title().endswith("projection")}
    assert set(projections) == {"x-y projection", "x-z projection", "y-z projection"}
    for ax in projections.values():
        assert ax.get_aspect() == 1.0  # equal mm on both axes
        bodies = [c for c in ax.collections if isinstance(c, PatchCollection)]
        assert len(bodies) == len(plan_plots.pose_indices(plan))
        # Each pose is discs of the body's radius along its backbone (in data units, mm).
        widths = [np.ptp(path.vertices, axis=0) for path in bodies[0].get_paths()]
        np.testing.assert_allclose(widths, plan.robot.outer_diameter, rtol=1e-6)
    gap_ax = next(ax for ax in flat if ax.get_ylabel() == "body-obstacle gap (mm)")
    assert gap_ax.get_xlabel() == "planned time (s)"
    line = next(ln for ln in gap_ax.get_lines() if ln.get_label().startswith("gap to the nearest"))
    gaps = plan.scene.clearance_of(plan.robot, plan.configurations).minimum
    np.testing.assert_allclose(line.get_ydata(), gaps)
    # The certified minimum bounds the continuous motion: no sample is closer.
    assert np.min(line.get_ydata()) >= plan.metrics.min_clearance_mm - 1e-9
    labels = _legend_texts(gap_ax)
    assert any(t.startswith("certified minimum") for t in labels) and "required clearance 2 mm" in labels


def test_the_body_is_drawn_at_its_diameter():
    from tdcr_planner.viz.robot3d import tube_surface

    s = np.linspace(0.0, np.pi, 40)
    line = np.column_stack([50 * np.cos(s), 50 * np.sin(s), 3 * s])  # a bent, climbing centreline
    surface = tube_surface(line, 4.0)
    assert surface.shape == (3, 40, 13)
    offsets = np.moveaxis(surface, 0, -1) - line[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(offsets, axis=-1), 4.0)
    tangent = np.gradient(line, axis=0)
    assert np.max(np.abs(np.einsum("nsk,nk->ns", offsets, tangent))) < 1e-6  # rings square to the line


def test_run_figure_names_the_quantity_and_keys_its_series(saved, tmp_path):
    log = _short_run(tmp_path)
    run_plots.plot_run(log, load_scene("case3"), tmp_path / "r.png")
    ax = saved[0].axes[2]
    assert ax.get_ylabel() == "actuation (mm)"  # one quantity; what the lines are is in the legends
    legends = [a for a in ax.get_children() if a.__class__.__name__ == "Legend"]
    keys = {lg.get_title().get_text(): [t.get_text() for t in lg.get_texts()] for lg in legends}
    assert keys == {"actuator": ["q11", "q12", "q21", "q22", "z_T"],
                    "series": ["command", "measured", "plan"]}


def test_figure11_legend_leaves_every_bar_visible(saved, tmp_path):
    log = _short_run(tmp_path)
    run_plots.figure11(log, tmp_path / "f.png")
    fig = saved[0]
    fig.canvas.draw()
    ax = fig.axes[0]
    legend = ax.get_legend().get_window_extent()
    assert legend.x0 >= ax.get_window_extent().x1  # beside the axes: no spike can hide behind it


@pytest.mark.parametrize("suffix", [".pdf", ".svg"])
def test_figures_write_vector_files(tmp_path, suffix):
    plan = _plan()
    path = plan_plots.plot_plan(plan, tmp_path / f"p{suffix}")
    head = path.read_bytes()[:200]
    assert head.startswith(b"%PDF") if suffix == ".pdf" else b"<svg" in head or b"<?xml" in head
    assert path.stat().st_size > 10_000
    run = run_plots.plot_run(_short_run(tmp_path), plan.scene, tmp_path / f"r{suffix}")
    assert run.stat().st_size > 10_000


def _short_run(tmp_path):
    """A 40-cycle closed-loop run of the stored case-3 plan, read back from its log."""
    from pathlib import Path

    from tdcr_planner.io.runlog import read_run_log
    from tdcr_planner.pipeline import SimulationSettings, simulate

    path = tmp_path / "short.csv"
    if not path.exists():
        plan = Plan.load(Path(__file__).parent / "data" / "case3_plan_seed1.json")
        simulate(plan, seed=0, log=path, settings=SimulationSettings(max_cycles=40))
    return read_run_log(path)


def test_plan_page_slider_is_in_seconds_of_the_timed_reference():
    from tdcr_planner.control.reference import Reference

    plan = _plan()
    data = plan_view(plan)
    ref = Reference.from_plan(plan, hold_s=0.0)
    assert data.times[0] == 0.0 and data.times[-1] == pytest.approx(ref.duration, abs=ref.period)
    slider = figure(data, max_frames=5).layout.sliders[0]
    assert slider.currentvalue.prefix == "t = " and slider.currentvalue.suffix == " s"


def test_run_figure13_labels_its_3d_axes(saved, tmp_path):
    from pathlib import Path

    from tdcr_planner.io.runlog import read_run_log
    from tdcr_planner.pipeline import SimulationSettings, simulate

    plan = Plan.load(Path(__file__).parent / "data" / "case3_plan_seed1.json")
    simulate(plan, seed=0, log=tmp_path / "run.csv", settings=SimulationSettings(max_cycles=15))
    run_plots.figure13(read_run_log(tmp_path / "run.csv"), plan.scene, tmp_path / "f.png")
    ax = saved[0].axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x (mm)", "y (mm)", "z (mm)")
    labels = _legend_texts(ax)
    assert len(labels) == len(set(labels)) and "actual tip (true)" in labels


def test_figures_9_and_10_say_which_panels_and_markers_they_show(saved, tmp_path):
    data = table4.measure(Robot.default(), 3, seed=0)
    table4._figure9(tmp_path / "f9.png", data)
    table4._figure10(tmp_path / "f10.png", Robot.default(), data)
    fig9, fig10 = saved
    assert fig9.get_suptitle().startswith("Figure 9 (the paper's panels b and c)")
    assert not any("9b" in ax.get_title() or "9c" in ax.get_title() for ax in fig9.axes)
    labels = _legend_texts(fig10.axes[0])
    assert "observation points (true)" in labels and len(labels) == len(set(labels))
    assert (fig10.axes[0].get_xlabel(), fig10.axes[0].get_zlabel()) == ("x (mm)", "z (mm)")


def test_gif_title_is_whole_and_its_time_has_a_unit(monkeypatch, tmp_path):
    from tdcr_planner.viz import animate

    kept = []
    monkeypatch.setattr(animate.plt, "close", kept.append)
    data = plan_view(_plan())
    data.title += ", and a long tail that must wrap onto a second line instead of being cut off"
    animate.write_gif(data, tmp_path / "a.gif", max_frames=3)
    title = kept[0].get_suptitle()
    assert title.replace("\n", " ").startswith(data.title)
    assert re.search(r"\nt = \d+\.\d\d s$", title)
    assert all(len(line) <= animate.TITLE_WIDTH for line in title.splitlines())
