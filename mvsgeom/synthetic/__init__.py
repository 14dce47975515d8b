"""mvsgeom.synthetic: rendered scenes with exact ground truth for every view.

One renderer (``render.cast_rays``: exact ray-primitive intersection of planes, spheres and
boxes) is behind everything here: ``synthetic_scene`` (textured, lit rooms for training and the
examples), ``patches`` (piecewise-planar patch scenes for tests and benchmarks) and the scene
strategies of ``mvsgeom.testing``. ``synthetic_scene(seed, style="photo")`` (``photo_style``,
``sensor``, ``photos``) makes the scenes look like photographs: photo textures, lights, a camera
pipeline, thin structures, real-use rigs, protocol plane ranges. ``augment`` holds the
training-time photometric augmentation and the per-image standardisation the network expects.
The ``atvsnet sample`` folder is written by ``atvsnet.pipelines.sample``.
"""

from .augment import PhotometricAugment, photometric_augment, standardize_images
from .photo_style import PhotoSceneOptions
from .photos import PhotoBank, photo_patch, random_photo_patch
from .render import Box, Hits, Plane, Sphere, cast_rays, footprint_covariance
from .scenes import synthetic_scene
from .sensor import SensorEffects, apply_sensor
from .textures import ImageTexture, TextureBank, WaveTexture

__all__ = [
    "synthetic_scene",
    "PhotoSceneOptions",
    "SensorEffects",
    "apply_sensor",
    "PhotoBank",
    "photo_patch",
    "random_photo_patch",
    "TextureBank",
    "WaveTexture",
    "ImageTexture",
    "Sphere",
    "Box",
    "Plane",
    "Hits",
    "cast_rays",
    "footprint_covariance",
    "PhotometricAugment",
    "photometric_augment",
    "standardize_images",
]
