"""The simulated robot: a friction-deformed plant and its sensors (not the estimator's model)."""

from .plant import FrictionPlant, PlantParams

__all__ = ["FrictionPlant", "PlantParams"]
