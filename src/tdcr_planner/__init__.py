"""tdcr-planner: plan and execute collision-free motion of two-segment tendon-driven continuum robots.

The public API, in the shape of scipy and filterpy: plain functions over a
few data classes.

>>> import tdcr_planner as tp
>>> robot = tp.load_robot()                      # or tp.load_robot("robot.toml")
>>> scene = tp.load_scene("case3")               # or a scene file
>>> p = tp.plan(robot, scene, rng=0)             # doctest: +SKIP
>>> p.ok, p.metrics.min_clearance_mm             # doctest: +SKIP
(True, 2.08...)
>>> run = tp.simulate(p, refiner="mpc", seed=0)  # doctest: +SKIP
>>> run.summary().result                         # doctest: +SKIP
'safe'

- ``Robot``, ``load_robot``: the robot model and its file (``[plant]`` checked too).
- ``Scene``, ``load_scene``: obstacles, clearance, start and goal.
- ``plan``: plan a motion (``method="code"``, the paper's CoDE, ``preset="default"``).
- ``Plan``, ``PlanMetrics``: a plan file and its certified metrics (``plan.ok``).
- ``certify``, ``Certificate``: a lower bound on a motion's continuous clearance;
  ``certify_moving``: the same for timed motions among moving obstacles.
- ``MOTIONS``, ``SimulatedTracker``, ``ObstacleReport``, ``PredictionSettings``, ``ReplanSettings``:
  obstacles that move (a scene's ``[obstacle.motion]`` kinds), where a tracker reports them, how
  the loop predicts them and how it replans among them.
- ``simulate``, ``SimulationSettings``, ``RunResult``, ``RunSummary``: the closed loop on a
  simulated or real robot.
- ``ClosedLoop``, ``LoopSettings``, ``RunRecorder``: the closed loop stepped by hand
  (``start()``, ``step()``, ``finish()``) and what records it.
- ``move``, ``MoveResult``: bring a robot to a plan's start along a certified, rate-limited motion.
- ``view``: the interactive 3D page (HTML) of a plan or a run.
- ``ShapeEstimator``: the UKF shape estimate from tip pose and encoders; it takes its model, an
  ``EstimatorModel`` (default the paper's ``VariableCurvatureModel``; ``CalibratedModel``).
- ``CalibratedEstimator``, ``ShapeModel``, ``load_shape_model``: the UKF over a calibrated shape
  model, the model (``model.toml`` from ``tdcr-planner calibrate``) and its reader (what
  ``--shape-model`` takes: ``"paper"`` or a path).
- ``run_campaign``: plan many scenes with many methods and seeds into OMPL's results database.
- ``METHODS``, ``CONTROLLERS``, ``PRESETS``, ``LINKS``: what ``method=``, ``refiner=``, ``preset=``,
  ``link=`` accept (``LINKS``: robot links by URL scheme, ``sim`` and ``udp``; add your own).
- ``SHAPES``, ``PLANTS``: obstacle shapes by scene-file ``type``, simulated plants by ``[plant] model``
  (``SHAPES.add(name, cls)`` and ``PLANTS.add(name, factory)`` register your own).

Names are imported on first use, so ``import tdcr_planner`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .errors import (
    ClearanceLostError,
    ConfigError,
    GenerationError,
    InputError,
    NotCertifiedError,
    SafetyError,
    StartNotClearError,
    UnreachableError,
)
from .model.robot import PAPER_GOAL, PAPER_START, Robot

if TYPE_CHECKING:
    from .campaign import run_campaign
    from .control import CONTROLLERS
    from .control.loop import ClosedLoop, LoopSettings, RunRecorder, RunResult, RunSummary
    from .control.replan import ReplanSettings
    from .estimation.calibrated_model import (
        CalibratedEstimator,
        CalibratedModel,
        ShapeModel,
        load_shape_model,
    )
    from .estimation.shape_model import EstimatorModel, VariableCurvatureModel
    from .estimation.ukf import ShapeEstimator
    from .link import LINKS
    from .pipeline import SimulationSettings, load_robot, simulate, view
    from .planning.certify import Certificate, certify, certify_moving
    from .planning.plan import Plan, PlanMetrics
    from .planning.planner import METHODS, PRESETS, plan
    from .reposition import MoveResult, move
    from .sim.models import PLANTS
    from .world.motion import MOTIONS
    from .world.obstacles import SHAPES
    from .world.scene import Scene, load_scene
    from .world.tracking import ObstacleReport, PredictionSettings, SimulatedTracker

__version__ = "0.1.0"

#: Public name -> module that defines it (imported by :func:`__getattr__` on first use).
_LAZY = {
    "Scene": "world.scene", "load_scene": "world.scene",
    "plan": "planning.planner", "METHODS": "planning.planner", "PRESETS": "planning.planner",
    "Plan": "planning.plan", "PlanMetrics": "planning.plan",
    "certify": "planning.certify", "Certificate": "planning.certify", "certify_moving": "planning.certify",
    "MOTIONS": "world.motion", "SimulatedTracker": "world.tracking", "ObstacleReport": "world.tracking",
    "PredictionSettings": "world.tracking", "ReplanSettings": "control.replan",
    "simulate": "pipeline", "load_robot": "pipeline", "view": "pipeline", "SimulationSettings": "pipeline",
    "RunResult": "control.loop", "RunSummary": "control.loop", "ClosedLoop": "control.loop",
    "LoopSettings": "control.loop", "RunRecorder": "control.loop",
    "LINKS": "link",
    "move": "reposition", "MoveResult": "reposition",
    "CONTROLLERS": "control",
    "ShapeEstimator": "estimation.ukf",
    "EstimatorModel": "estimation.shape_model", "VariableCurvatureModel": "estimation.shape_model",
    "CalibratedEstimator": "estimation.calibrated_model", "ShapeModel": "estimation.calibrated_model",
    "load_shape_model": "estimation.calibrated_model", "CalibratedModel": "estimation.calibrated_model",
    "run_campaign": "campaign",
    "SHAPES": "world.obstacles", "PLANTS": "sim.models",
}

__all__ = ["Robot", "load_robot", "Scene", "load_scene", "plan", "Plan", "PlanMetrics", "certify",
           "Certificate", "simulate", "SimulationSettings", "ClosedLoop", "LoopSettings", "RunRecorder",
           "move", "MoveResult", "view", "RunResult", "RunSummary",
           "ShapeEstimator", "EstimatorModel", "VariableCurvatureModel", "CalibratedModel",
           "CalibratedEstimator", "ShapeModel", "load_shape_model", "run_campaign",
           "METHODS", "PRESETS", "CONTROLLERS", "LINKS", "SHAPES", "PLANTS",
           "PAPER_START", "PAPER_GOAL", "certify_moving", "MOTIONS", "SimulatedTracker", "ObstacleReport",
           "PredictionSettings", "ReplanSettings",
           "ConfigError", "GenerationError", "InputError", "NotCertifiedError", "SafetyError",
           "StartNotClearError", "ClearanceLostError", "UnreachableError"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
