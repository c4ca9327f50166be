"""mimika: marker-based facial performance capture.

Marker takes (C3D, CSV, TRC) drive a scanned face through the six-weight rig of Peszor,
Wojciechowski and Wojciechowska (Eq. 8); frames are rendered offscreen or exported as UsdSkel.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
