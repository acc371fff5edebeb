"""The robot model: geometry and limits (:mod:`.robot`), constant-curvature kinematics
(:mod:`.kinematics`), inverse kinematics (:mod:`.ik`), reach and plan endpoints
(:mod:`.reach`, :mod:`.endpoints`), what a measured value may be (:mod:`.plausibility`) and the
actuation rate limit (:mod:`.rate_limit`)."""
