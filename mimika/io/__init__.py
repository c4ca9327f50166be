"""mimika.io: files in and out of engine records (C3D, CSV, TRC, meshes, layouts, fiducials,
example shapes, USD). Images (PNG, EXR) are read and written by :mod:`mimika.render`.

May import :mod:`mimika.engine`; the engine never imports this package.
"""

from mimika.io.fiducials import load_fiducial_template, read_fiducials, write_fiducials, write_preview
from mimika.io.layout import format_layout, read_layout
from mimika.io.markers import read_markers
from mimika.io.mesh import check_head_size, read_mesh
from mimika.io.shapes import read_shapes, write_shapes
from mimika.io.takes import read_take, write_take
from mimika.io import usd
from mimika.io.usd import write_skel

__all__ = ["load_fiducial_template", "read_fiducials", "write_fiducials", "write_preview", "read_layout", "format_layout", "read_markers", "read_mesh", "check_head_size", "read_shapes", "write_shapes", "usd", "write_skel", "read_take", "write_take"]
