"""mimika.engine: pure geometry and motion on numpy and scipy.

Records (Take, MarkerLayout, Fiducials, Rig), the six-weight rig of Peszor et al. (Eq. 3-8),
retargeting and take clean-up. This package imports nothing from :mod:`mimika.io`.
"""

from mimika.engine.associate import Association, associate
from mimika.engine.build import build_rig
from mimika.engine.cleanup import FilterReport, Gap, GapReport, StabilizeReport
from mimika.engine.deform import apply_transforms, deform, displacements, iter_deform
from mimika.engine.fiducials import FiducialDetection, FiducialTemplate, SanityFlag, check_fiducials, detect_fiducials, find_fiducials
from mimika.engine.filters import lowpass, lowpass_report, resample, resample_report
from mimika.engine.folds import Folds, turned_faces
from mimika.engine.gaps import fill_gaps, fill_gaps_report
from mimika.engine.jaw import JawMotion, fit_jaw
from mimika.engine.meshgraph import edge_graph, nearest_vertices, point_triangle_closest, shortest_paths
from mimika.engine.meshprep import PreprocessReport, mesh_summary, preprocess_mesh
from mimika.engine.missing import fill_missing_displacements
from mimika.engine.neck import add_neck, body_transforms, neck_weights, pose
from mimika.engine.placement import Placement, place_markers
from mimika.engine.records import DEFAULT_SEPARATIONS, FIDUCIAL_NAMES, ExampleShapes, Fiducials, MarkerLayout, Take
from mimika.engine.retarget import Retarget, group_gains, retarget
from mimika.engine.rig import N_INFLUENCES, Rig, mesh_hash
from mimika.engine.rigid import invert_transforms, kabsch, umeyama
from mimika.engine.surface import closest_points, intersect_lines
from mimika.engine.train import train_rig, training_error
from mimika.engine.triangulate import TriangulationReport, explain_triangulation, triangles_from_layout, triangulate_markers, validate_triangulation
from mimika.engine.curvature import paraboloid_curvature
from mimika.engine.spikes import Spike, SpikeReport, find_spikes, remove_spikes, remove_spikes_report
from mimika.engine.stabilize import stabilize, stabilize_report
from mimika.engine.swaps import Swap, SwapReport, find_swaps, fix_swaps, fix_swaps_report
from mimika.engine.warp import FiducialWarp

__all__ = [
    "find_spikes",
    "remove_spikes",
    "remove_spikes_report",
    "Spike",
    "SpikeReport",
    "find_swaps",
    "fix_swaps",
    "fix_swaps_report",
    "Swap",
    "SwapReport",
    "fill_missing_displacements",
    "turned_faces",
    "Folds",
    "retarget",
    "Retarget",
    "group_gains",
    "FiducialWarp",
    "kabsch",
    "umeyama",
    "invert_transforms",
    "build_rig",
    "train_rig",
    "training_error",
    "ExampleShapes",
    "triangulate_markers",
    "explain_triangulation",
    "triangles_from_layout",
    "validate_triangulation",
    "TriangulationReport",
    "associate",
    "Association",
    "edge_graph",
    "nearest_vertices",
    "shortest_paths",
    "point_triangle_closest",
    "find_fiducials",
    "detect_fiducials",
    "check_fiducials",
    "FiducialTemplate",
    "FiducialDetection",
    "SanityFlag",
    "place_markers",
    "Placement",
    "closest_points",
    "intersect_lines",
    "paraboloid_curvature",
    "preprocess_mesh",
    "mesh_summary",
    "PreprocessReport",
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
    "add_neck",
    "neck_weights",
    "fit_jaw",
    "JawMotion",
    "body_transforms",
    "pose",
    "fill_gaps",
    "fill_gaps_report",
    "stabilize",
    "stabilize_report",
    "lowpass",
    "lowpass_report",
    "resample",
    "resample_report",
    "Gap",
    "GapReport",
    "StabilizeReport",
    "FilterReport",
]
