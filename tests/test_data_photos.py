"""``--data photos:DIR``: photos without depth as a training source (structure from motion once,
then pseudo-labels), and a reconstruct / sample output folder reused as it is."""

from __future__ import annotations

import os

import pytest
import torch

import atvsnet.pipelines.sfm
from atvsnet.pipelines.data import open_source, photo_scene
from atvsnet.pipelines.sample import write_sample
from mvsgeom.io import read_mvsnet
from mvsgeom.synthetic import TextureBank

try:
    import pycolmap  # noqa: F401

    HAVE_PYCOLMAP = True
except ImportError:
    HAVE_PYCOLMAP = False


def _sample(tmp_path_factory, **size):
    if not TextureBank().available:
        pytest.skip("photo textures need scikit-image")
    root = tmp_path_factory.mktemp("photos") / "s"
    write_sample(root, seed=3, **size)
    return root


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return _sample(tmp_path_factory, views=3, height=96, width=128)


@pytest.fixture(scope="module")
def sample(tmp_path_factory):  # enough views and pixels for structure from motion
    return _sample(tmp_path_factory, views=12, height=180, width=240)


def test_an_output_folder_is_used_as_it_is_with_pseudo_labels_near_the_truth(small, tmp_path):
    sample = small
    assert photo_scene(sample, tmp_path / "work") == sample / "scene"
    ds = open_source(f"photos:{sample}", views=2, cache=tmp_path / "cache", shuffle=False)
    s = ds[0]
    truth = read_mvsnet(sample / "scene", views=[s.names[0]]).depth[0, 0]
    label = s.depth[0, 0]
    kept = (label > 0) & (truth > 0)
    assert float(kept.float().mean()) > 0.05  # 96x128 processed at half size: few confident pixels
    rel = ((label - truth).abs() / truth)[kept]
    # measured 0.016 (8.6 % of the pixels labelled); a wrong depth is off by tens of percent
    assert float(rel.median()) < 0.04, float(rel.median())
    assert not (tmp_path / "cache" / "photos").exists()  # no structure from motion was run


def test_no_cache_or_no_folder_is_refused(tmp_path):
    with pytest.raises(ValueError, match="cache"):
        open_source(f"photos:{tmp_path}", views=2)
    with pytest.raises(ValueError, match="not a folder"):
        photo_scene(tmp_path / "missing", tmp_path / "work")


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_PYCOLMAP, reason="structure from motion needs pycolmap")
def test_photos_run_structure_from_motion_once_and_again_when_they_change(
    sample, tmp_path, monkeypatch
):
    photos = tmp_path / "photos"
    photos.mkdir()
    for f in sorted((sample / "photos").iterdir()):
        (photos / f.name).write_bytes(f.read_bytes())
    scene = photo_scene(photos, tmp_path / "cache" / "photos")
    cams = read_mvsnet(scene)
    assert cams.num_views == 12 and cams.disparity_range is not None
    assert bool((cams.disparity_range[:, 0] < cams.disparity_range[:, 1]).all())

    def no_sfm(*args, **kwargs):
        raise AssertionError("structure from motion ran again")

    monkeypatch.setattr(atvsnet.pipelines.sfm, "photo_cameras", no_sfm)
    assert photo_scene(photos, tmp_path / "cache" / "photos") == scene  # reused
    ds = open_source(
        f"photos:{photos}", views=2, cache=tmp_path / "cache", shuffle=False
    )  # reused too
    label = ds[0].depth[0, 0]
    assert torch.isfinite(label).all() and float((label > 0).float().mean()) > 0.1
    first = sorted(photos.iterdir())[0]
    os.utime(first, ns=(first.stat().st_atime_ns, first.stat().st_mtime_ns + 10**9))
    with pytest.raises(AssertionError, match="ran again"):
        photo_scene(photos, tmp_path / "cache" / "photos")  # the photos changed: not reused
