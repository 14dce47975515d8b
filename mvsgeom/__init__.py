"""mvsgeom: exact, masked, differentiable multi-view-stereo geometry for PyTorch, on Kornia.

Conventions (``docs/conventions.md``): images ``(B, C, H, W)``, cost volumes
``(B, C, D, H, W)``, planes ``(B, D)`` disparities (``1 / z``), intrinsics ``(B, 3, 3)`` in
pixels with integer pixel centres, extrinsics ``cam_T_world`` (world to camera, OpenCV axes),
``src_T_ref = src_T_world @ inverse(ref_T_world)``, and every sampled quantity with a bool mask.

Subpackages: ``mvsgeom.io`` (file formats, ``read_scene``), ``mvsgeom.synthetic`` (the renderer,
``synthetic_scene``), ``mvsgeom.testing`` (hypothesis strategies). The core never imports them.

Validation: every op checks its inputs' shapes, dtypes and devices, and the values that would make
it silently wrong (non-pinhole ``K``, non-rigid poses), naming the argument. The value checks cost
a host synchronisation each; ``mvsgeom.checks`` turns them off (``MVSGEOM_CHECKS=0``, or
``with mvsgeom.checks.disabled(): ...``) where the inputs were validated once already.
"""

from .core import checks
from .core.checks import (
    DTypeError,
    ShapeError,
    check_choice,
    check_intrinsics,
    check_planes,
    check_rigid,
    check_shapes,
)
from .core.batch import SceneBatch, collate_scenes
from .core.camera import look_at, pixel_rays, relative_pose, scale_intrinsics
from .core.align import Similarity, similarity_align
from .core.classical import NAIVE_ZNCC, classical_mvs
from .core.consistency import geometric_cost_volume, geometric_error, photometric_error
from .core.disparity import depth_to_disparity, disparity_to_depth, usable, valid_planes
from .core.fusion import FUSION_PRESETS, FusedCloud, fuse_depth_maps
from .core.hull import visual_hull
from .core.metrics import METRIC_NAMES, depth_metrics
from .core.planes import disparity_planes, disparity_planes_from_depth, plane_span
from .core.pointcloud import nearest_distances, pointcloud_metrics
from .core.projection import project_disparity
from .core.ranges import PLANE_PROTOCOLS, plane_range, planes_from_range, with_plane_range
from .core.regression import confidence, expected_disparity
from .core.scene import Scene
from .core.splat import splat_points
from .core.selfsup import (
    SelfSupervisedLoss,
    disparity_smoothness,
    geometric_consistency,
    photometric_reconstruction,
    self_supervised_loss,
)
from .core.sweep import plane_sweep
from .core.transforms import CenterCrop, Compose, RandomCrop, Resize, crop_scene, resize_scene
from .core.volumes import concat_volume, groupwise_correlation, variance_volume
from .core.viewselect import *  # noqa: F403 - the view-selection names, listed once there
from .core.viewselect import __all__ as _viewselect
from .core.warp import rescale_disparity, warp_by_disparity

__version__ = "0.1.0"

__all__ = [
    "checks",
    "ShapeError",
    "DTypeError",
    "check_shapes",
    "check_choice",
    "check_intrinsics",
    "check_rigid",
    "check_planes",
    "Scene",
    "SceneBatch",
    "collate_scenes",
    "depth_to_disparity",
    "disparity_to_depth",
    "usable",
    "valid_planes",
    "relative_pose",
    "scale_intrinsics",
    "look_at",
    "pixel_rays",
    "disparity_planes",
    "disparity_planes_from_depth",
    "plane_span",
    "project_disparity",
    "plane_sweep",
    "warp_by_disparity",
    "rescale_disparity",
    "geometric_cost_volume",
    "photometric_error",
    "geometric_error",
    "visual_hull",
    "concat_volume",
    "variance_volume",
    "groupwise_correlation",
    "expected_disparity",
    "confidence",
    "depth_metrics",
    "METRIC_NAMES",
    "fuse_depth_maps",
    "FusedCloud",
    "FUSION_PRESETS",
    "pointcloud_metrics",
    "nearest_distances",
    "classical_mvs",
    "NAIVE_ZNCC",
    "PLANE_PROTOCOLS",
    "plane_range",
    "with_plane_range",
    "planes_from_range",
    "resize_scene",
    "crop_scene",
    "Resize",
    "RandomCrop",
    "CenterCrop",
    "Compose",
    *_viewselect,
    "similarity_align",
    "Similarity",
    "splat_points",
    "photometric_reconstruction",
    "geometric_consistency",
    "disparity_smoothness",
    "self_supervised_loss",
    "SelfSupervisedLoss",
]
