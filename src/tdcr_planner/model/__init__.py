"""The robot model: geometry and limits (:mod:`.robot`), constant-curvature kinematics
(:mod:`.kinematics`), inverse kinematics (:mod:`.ik`), reach (:mod:`.reach`), what a measured
value may be (:mod:`.plausibility`) and the actuation rate limit (:mod:`.rate_limit`).

A scene's start and goal solved for a robot are a planning problem's:
:mod:`tdcr_planner.planning.endpoints`.
"""
