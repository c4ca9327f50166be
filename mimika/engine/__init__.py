"""mimika.engine: pure geometry and motion on numpy and scipy.

Records (Take, MarkerLayout, Fiducials, Rig), the six-weight rig of Peszor et al. (Eq. 3-8),
retargeting and take clean-up. This package imports nothing from :mod:`mimika.io`.
"""

from mimika.engine.deform import apply_transforms, deform, displacements, iter_deform
from mimika.engine.records import DEFAULT_SEPARATIONS, FIDUCIAL_NAMES, Fiducials, MarkerLayout, Take
from mimika.engine.rig import N_INFLUENCES, Rig, mesh_hash

__all__ = [
    "Take",
    "MarkerLayout",
    "Fiducials",
    "Rig",
    "FIDUCIAL_NAMES",
    "DEFAULT_SEPARATIONS",
    "N_INFLUENCES",
    "mesh_hash",
    "deform",
    "displacements",
    "iter_deform",
    "apply_transforms",
]
