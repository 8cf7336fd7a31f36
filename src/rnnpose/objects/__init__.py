"""Object models: meshes, surface points, diameters, symmetries, registries."""

from rnnpose.objects.bop import (
    bop_object_id,
    bop_object_name,
    is_symmetric,
    load_bop_models,
    read_models_info,
    symmetry_transformations,
)
from rnnpose.objects.bop_format import (
    BopEstimate,
    BopResults,
    BopTarget,
    GtInstance,
    RejectedRow,
    pose_from_bop,
    read_bop_results,
    read_scene_camera,
    read_scene_gt,
    read_test_targets,
)
from rnnpose.objects.bop_scenes import EvalPairs, best_estimates, log_rejected, match_estimates, pair_estimates_with_gt
from rnnpose.objects.bop_folder import BopFolder
from rnnpose.objects.builtin import BUILTIN_OBJECTS, builtin_objects, builtin_mesh
from rnnpose.objects.io import Units, concatenate_keeping_visuals, load_mesh, load_mesh_folder
from rnnpose.objects.model import (
    DEFAULT_NUM_POINTS,
    ObjectModel,
    compute_diameter,
    farthest_point_sampling,
    sample_surface_points,
)
from rnnpose.objects.registry import ObjectRegistry

__all__ = [
    "BUILTIN_OBJECTS",
    "DEFAULT_NUM_POINTS",
    "BopEstimate",
    "BopFolder",
    "BopResults",
    "BopTarget",
    "EvalPairs",
    "GtInstance",
    "ObjectModel",
    "ObjectRegistry",
    "RejectedRow",
    "Units",
    "best_estimates",
    "bop_object_id",
    "bop_object_name",
    "builtin_mesh",
    "builtin_objects",
    "compute_diameter",
    "concatenate_keeping_visuals",
    "farthest_point_sampling",
    "is_symmetric",
    "load_bop_models",
    "load_mesh",
    "load_mesh_folder",
    "log_rejected",
    "match_estimates",
    "pair_estimates_with_gt",
    "pose_from_bop",
    "read_bop_results",
    "read_models_info",
    "read_scene_camera",
    "read_scene_gt",
    "read_test_targets",
    "sample_surface_points",
    "symmetry_transformations",
]
