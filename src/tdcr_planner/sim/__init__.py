"""The simulated robots (a friction-deformed vertebra chain, a Cosserat rod) and their sensors.

Neither is the estimator's model; :func:`make_plant` builds the one a robot file or ``--plant`` names.
"""

from .cosserat import CosseratParams, CosseratPlant
from .factory import PLANT_MODELS, PLANTS, make_plant
from .plant import FrictionPlant, PlantParams

__all__ = ["FrictionPlant", "PlantParams", "CosseratPlant", "CosseratParams", "make_plant", "PLANT_MODELS",
           "PLANTS"]
