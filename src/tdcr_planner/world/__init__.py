"""What the robot moves among: scenes (:mod:`.scene`), obstacle shapes (:mod:`.obstacles`),
exact clearance queries (:mod:`.clearance`) and the signed-distance grid (:mod:`.sdf_grid`).

The random scene families live in :mod:`tdcr_planner.campaign.generator`: they certify a motion
through each scene, so they sit above planning.
"""
