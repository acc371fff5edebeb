"""Shape estimation from tip pose and encoders: variable-curvature model and UKF (paper section 4)."""

from .shape_model import shape_frames, shape_points, shape_tip_pose

__all__ = ["shape_frames", "shape_points", "shape_tip_pose"]
