"""atvsnet.data: multi-view scenes from synthetic rendering and from the formats users bring.

Everything produces a :class:`Scene` (``images (V, 3, H, W)``, ``K (V, 3, 3)``,
``cam_T_world (V, 4, 4)``, optional ``depth (V, 1, H, W)`` with 0 = unknown, optional
``disparity_range (V, 2)``); ``collate_scenes`` batches them into ``(B, V, ...)``.
See ``docs/data.md``.
"""

from .augment import PhotometricAugment, photometric_augment, standardize_images
from .collate import SceneBatch, collate_scenes
from .datasets import SPLITS, SceneDataset, SyntheticDataset, SyntheticStream, synthetic_seed
from .formats import (
    FORMATS,
    MissingExtraError,
    SceneCameras,
    SceneFormatError,
    detect_format,
    read_cameras,
    read_colmap,
    read_deepmvs,
    read_demon_h5,
    read_demon_pairs,
    read_mvsnet,
    read_mvsnet_cam,
    read_pair,
    read_pfm,
    read_release,
    read_scene,
    write_mvsnet,
    write_mvsnet_cam,
    write_pair,
    write_pfm,
)
from .planes import PLANE_PROTOCOLS, plane_range, planes_from_range, with_plane_range
from .preview import preview_panel
from .scene import Scene
from .synthetic import synthetic_scene
from .textures import TextureBank
from .transforms import CenterCrop, Compose, RandomCrop, Resize, crop_scene, resize_scene
from .views import select_by_baseline, select_by_scores

__all__ = [
    "Scene", "SceneBatch", "collate_scenes",
    "synthetic_scene", "TextureBank",
    "read_scene", "read_cameras", "detect_format", "FORMATS", "SceneCameras", "SceneFormatError",
    "MissingExtraError",
    "read_mvsnet", "write_mvsnet", "read_mvsnet_cam", "write_mvsnet_cam", "read_pair", "write_pair",
    "read_pfm", "write_pfm", "read_release", "read_demon_pairs", "read_deepmvs", "read_colmap", "read_demon_h5",
    "PLANE_PROTOCOLS", "plane_range", "with_plane_range", "planes_from_range",
    "PhotometricAugment", "photometric_augment", "standardize_images",
    "resize_scene", "crop_scene", "Resize", "RandomCrop", "CenterCrop", "Compose",
    "select_by_scores", "select_by_baseline",
    "SceneDataset", "SyntheticDataset", "SyntheticStream", "SPLITS", "synthetic_seed",
    "preview_panel",
]
