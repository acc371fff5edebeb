"""The colours every figure and page shares (matplotlib PNGs, GIFs and plotly pages alike).

One palette, so that an obstacle, the plan or the true body looks the same in
``plan --plot``, ``reproduce``'s figures, ``animate`` and ``view``. Colours are
hex strings, which both matplotlib and plotly read.
"""

from __future__ import annotations

__all__ = ["OBSTACLE", "OBSTACLE_OPACITY", "STEM", "PLANNED", "PLANNED_TIP", "PLANNED_MID", "ESTIMATED",
           "TRUE", "MEASURED", "CONSTANT_CURVATURE", "GOAL"]

#: Obstacles: red, as in the paper's figures (the colour of danger in the clearance plots too).
OBSTACLE = "#d62728"
#: Opacity of an obstacle's surface (the robot behind it stays visible).
OBSTACLE_OPACITY = 0.35
#: The rigid stem below segment 1.
STEM = "#666666"
#: The plan: its body, its tip path (dark: it must stand out from the body drawn along it), its mid path.
PLANNED = "#1f77b4"
PLANNED_TIP = "#222222"
PLANNED_MID = "#17becf"
#: The UKF's estimate.
ESTIMATED = "#ff7f0e"
#: The simulated robot's true body.
TRUE = "#2ca02c"
#: The tracker's measured tip.
MEASURED = "#9467bd"
#: The constant-curvature shape of the encoders.
CONSTANT_CURVATURE = "#7f7f7f"
#: The goal marker.
GOAL = "#2ca02c"
