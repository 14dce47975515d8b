"""mvsgeom.synthetic.photos: patches against explicit references (index arithmetic, exact bilinear
interpolation of linear images), colour maps, the photo bank's files and errors."""

from __future__ import annotations

import importlib.util
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mvsgeom.synthetic.photos import EXCLUDED, PhotoBank, photo_patch, random_photo_patch


def skimage_bank() -> PhotoBank:
    if importlib.util.find_spec("skimage") is None:
        pytest.skip("scikit-image is not installed (the 'data' extra): no bundled photos")
    return PhotoBank()


def ramp(H: int = 60, W: int = 80) -> tuple[torch.Tensor, torch.Tensor]:
    """A float64 image that is linear in (x, y) per channel, and its (3, 3) coefficients."""
    coef = torch.tensor(
        [[0.004, 0.003, 0.1], [-0.002, 0.005, 0.5], [0.001, -0.004, 0.6]], dtype=torch.float64
    )
    y, x = torch.meshgrid(
        torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij"
    )
    return coef[:, 0, None, None] * x + coef[:, 1, None, None] * y + coef[:, 2, None, None], coef


@settings(max_examples=25, deadline=None)
@given(
    angle=st.floats(-180, 180),
    scale=st.floats(0.7, 3.0),
    flip=st.booleans(),
    cx=st.floats(30, 50),
    cy=st.floats(25, 35),
)
def test_patch_samples_a_linear_image_exactly_where_the_formula_says(angle, scale, flip, cx, cy):
    img, coef = ramp()
    h, w = 9, 13
    patch = photo_patch(img, (h, w), center=(cx, cy), scale=scale, angle=angle, flip=flip)
    y, x = torch.meshgrid(
        torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij"
    )
    if flip:
        x = (w - 1) - x
    dx, dy = x - (w - 1) / 2, y - (h - 1) / 2
    a = math.radians(angle)
    sx = cx + (math.cos(a) * dx - math.sin(a) * dy) / scale
    sy = cy + (math.sin(a) * dx + math.cos(a) * dy) / scale
    expected = coef[:, 0, None, None] * sx + coef[:, 1, None, None] * sy + coef[:, 2, None, None]
    torch.testing.assert_close(patch, expected, atol=1e-9, rtol=0)


def test_quarter_turn_is_index_arithmetic():
    img = torch.rand(3, 30, 40, generator=torch.Generator().manual_seed(0))
    n, c, (x0, y0) = 7, 3, (20, 15)
    patch = photo_patch(img, (n, n), center=(x0, y0), angle=90.0)
    ref = torch.empty(3, n, n)
    for y in range(n):
        for x in range(n):  # R(90) (x - c, y - c) = (-(y - c), x - c)
            ref[:, y, x] = img[:, y0 + (x - c), x0 - (y - c)]
    torch.testing.assert_close(patch, ref, atol=1e-5, rtol=0)


def test_colour_maps():
    img = torch.rand(3, 20, 20, generator=torch.Generator().manual_seed(1))
    base = photo_patch(img, (8, 8), center=(10, 10))
    gains = (1.5, 0.5, 1.0)
    torch.testing.assert_close(
        photo_patch(img, (8, 8), center=(10, 10), gains=gains),
        (base * torch.tensor(gains).view(3, 1, 1)).clamp(0, 1),
    )
    torch.testing.assert_close(photo_patch(img, (8, 8), center=(10, 10), gamma=2.0), base**2)
    grey = photo_patch(img, (8, 8), center=(10, 10), saturation=0.0)
    torch.testing.assert_close(grey[0], 0.299 * base[0] + 0.587 * base[1] + 0.114 * base[2])
    assert torch.equal(grey[0], grey[1]) and torch.equal(grey[1], grey[2])


def test_patch_errors():
    img = torch.rand(3, 10, 10)
    for kwargs, word in [
        (dict(scale=0.0), "scale"),
        (dict(gamma=-1.0), "gamma"),
        (dict(scale=math.nan), "scale"),
    ]:
        with pytest.raises(ValueError, match=word):
            photo_patch(img, (4, 4), center=(5, 5), **kwargs)
    with pytest.raises(ValueError, match="image"):
        photo_patch(torch.rand(2, 10, 10), (4, 4), center=(5, 5))
    with pytest.raises(ValueError, match="size"):
        photo_patch(img, (0, 4), center=(5, 5))


def test_bank_reads_user_folders_and_excludes_evaluation_images(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (12, 20, 3), dtype=np.uint8)
    grey = rng.integers(0, 256, (30, 10), dtype=np.uint8)
    (tmp_path / "sub").mkdir()
    Image.fromarray(rgb).save(tmp_path / "a.png")
    Image.fromarray(grey).save(tmp_path / "sub" / "b.PNG")
    Image.fromarray(rgb).save(tmp_path / EXCLUDED[0])
    (tmp_path / "notes.txt").write_text("not a photo")
    bank = PhotoBank([tmp_path], skimage=False)
    assert [p.name for p in bank.paths] == ["a.png", "b.PNG"]
    torch.testing.assert_close(bank.image(0), torch.from_numpy(rgb).permute(2, 0, 1).float() / 255)
    b = bank.image(1)
    assert b.shape == (3, 30, 10) and torch.equal(b[0], b[2])
    torch.testing.assert_close(b[0], torch.from_numpy(grey).float() / 255)
    small = PhotoBank([tmp_path], skimage=False, max_size=10)
    assert max(small.image(0).shape[1:]) == 10 and small.image(0).shape[1:] == (6, 10)
    with pytest.raises(IndexError, match="index"):
        bank.image(2)


def test_bank_errors(tmp_path):
    with pytest.raises(ValueError, match="is not a folder"):
        PhotoBank([tmp_path / "missing"])
    with pytest.raises(ValueError, match="no photos"):
        PhotoBank([tmp_path], skimage=False)
    (tmp_path / "broken.jpg").write_bytes(b"\x00" * 50)
    with pytest.raises(ValueError, match="broken.jpg"):
        PhotoBank([tmp_path], skimage=False).image(0)
    with pytest.raises(ValueError, match="max_size"):
        PhotoBank(max_size=2)


def test_skimage_photos_ship_without_the_motorcycle():
    bank = skimage_bank()
    names = {p.name for p in bank.paths}
    assert {"astronaut.png", "coffee.png", "chelsea.png", "rocket.jpg"} <= names
    assert not names & set(EXCLUDED)


def test_random_patches_are_seeded_in_range_and_varied():
    bank = skimage_bank()
    patches = [
        random_photo_patch(bank, (24, 32), torch.Generator().manual_seed(s))[0] for s in range(6)
    ]
    again = random_photo_patch(bank, (24, 32), torch.Generator().manual_seed(0))[0]
    assert torch.equal(patches[0], again)
    assert all(
        p.shape == (3, 24, 32) and torch.isfinite(p).all() and p.min() >= 0 and p.max() <= 1
        for p in patches
    )
    assert len({round(float(p.mean()), 6) for p in patches}) == 6
