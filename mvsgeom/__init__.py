"""mvsgeom: exact, masked, differentiable multi-view-stereo geometry for PyTorch, on Kornia.

Conventions (``docs/conventions.md``): images ``(B, C, H, W)``, cost volumes
``(B, C, D, H, W)``, planes ``(B, D)`` disparities (``1 / z``), intrinsics ``(B, 3, 3)`` in
pixels with integer pixel centres, extrinsics ``cam_T_world`` (world to camera, OpenCV axes),
``src_T_ref = src_T_world @ inverse(ref_T_world)``, and every sampled quantity with a bool mask.
"""

from ._checks import ShapeError
from .atomic import atomic_write
from .camera import relative_pose, scale_intrinsics
from .classical import NAIVE_ZNCC, classical_mvs
from .consistency import geometric_cost_volume, geometric_error, photometric_error
from .fusion import FUSION_PRESETS, FusedCloud, fuse_depth_maps
from .hull import visual_hull
from .metrics import METRIC_NAMES, depth_metrics
from .planes import disparity_planes, disparity_planes_from_depth
from .ply import PLYError, read_ply, write_ply
from .pointcloud import nearest_distances, pointcloud_metrics
from .projection import project_disparity
from .regression import confidence, expected_disparity
from .selfsup import (
    SelfSupervisedLoss,
    disparity_smoothness,
    geometric_consistency,
    photometric_reconstruction,
    self_supervised_loss,
)
from .sweep import plane_sweep
from .volumes import concat_volume, groupwise_correlation, variance_volume
from .warp import rescale_disparity, warp_by_disparity

__version__ = "0.1.0"

__all__ = [
    "ShapeError",
    "relative_pose",
    "scale_intrinsics",
    "disparity_planes",
    "disparity_planes_from_depth",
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
    "write_ply",
    "read_ply",
    "PLYError",
    "classical_mvs",
    "NAIVE_ZNCC",
    "atomic_write",
    "photometric_reconstruction",
    "geometric_consistency",
    "disparity_smoothness",
    "self_supervised_loss",
    "SelfSupervisedLoss",
]
