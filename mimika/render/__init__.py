"""mimika.render: offscreen rendering of rigged faces and frame comparison (METHOD.md §11).

Headless OpenGL (moderngl on EGL), Eq. 8 on the CPU or in a vertex shader, PNG/EXR output,
overlays, and the frame-diff engine behind ``mimika diff``.
"""

from mimika.render.camera import Camera, frame_bounds, parse_camera
from mimika.render.context import check_gl, context_lock, create_context, is_software, shader_source
from mimika.render.diff import (DiffReport, FrameDiff, compare_curves, compare_images, compare_point_caches, compare_points,
                                compare_sequences, compare_takes)
from mimika.render.images import linear_to_srgb, read_exr, read_image, read_png, srgb_to_linear, write_exr, write_png
from mimika.render.lights import read_lights, scale_lights
from mimika.render.normals import VertexNormals
from mimika.render.renderer import CLAY, DEFAULT_BACKGROUND, DEFAULT_LIGHTS, Renderer

__all__ = [
    "Renderer",
    "compare_sequences",
    "compare_images",
    "compare_point_caches",
    "compare_points",
    "compare_takes",
    "compare_curves",
    "DiffReport",
    "FrameDiff",
    "Camera",
    "frame_bounds",
    "parse_camera",
    "create_context",
    "context_lock",
    "is_software",
    "check_gl",
    "shader_source",
    "VertexNormals",
    "write_png",
    "read_png",
    "write_exr",
    "read_exr",
    "read_image",
    "srgb_to_linear",
    "linear_to_srgb",
    "DEFAULT_LIGHTS",
    "read_lights",
    "scale_lights",
    "DEFAULT_BACKGROUND",
    "CLAY",
]
