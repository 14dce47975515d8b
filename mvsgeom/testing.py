"""Hypothesis strategies for property tests of multi-view geometry.

Everything here is *drawn* by hypothesis (so it shrinks and replays), never seeded: intrinsics,
camera rigs with overlapping views, rigs with a source image of another size, near-identity rigs,
degenerate rigs on purpose, and planar / piecewise-planar scenes with the **exact** disparity map
of every view (ray-plane intersection, nearest visible plane).

All tensors are ``torch.float64`` in mvsgeom's shapes (``K (B, V, 3, 3)``, ``cam_T_world
(B, V, 4, 4)``, per-view maps ``(B, 1, H, W)``); cast them for float32 tests. The scenes'
exact disparity comes from the one renderer, ``mvsgeom.synthetic.render.cast_rays`` (float64 ray
casting of bounded planes, from the world description), and the cameras from ``mvsgeom.look_at``,
never from the ops under test (projection, sweeps, warps); mvsgeom does not import this module.

Conventions are mvsgeom's: ``cam_T_world`` maps world to camera (x right, y down, z forward),
integer pixel centres, disparity ``1/z``; a disparity map holds 0 where no plane is hit in front
of the camera ("no estimate").

Example:
    >>> from hypothesis import given, settings
    >>> import mvsgeom.testing as mt
    >>> @settings(max_examples=5)
    ... @given(scene=mt.planar_scenes(mt.camera_rigs(num_views=2)))
    ... def test_scene(scene):
    ...     K_ref, K_src, src_T_ref = scene.rig.pair(1)
    ...     assert scene.disparity[0].shape == (1, 1) + scene.rig.sizes[0]
    >>> test_scene()

Requires the test extra: ``pip install mvsgeom-atvsnet[test]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from mvsgeom.core.camera import look_at as _look_at_tensors
from mvsgeom.core.camera import pixel_rays
from mvsgeom.synthetic.render import Plane, cast_rays

try:
    from hypothesis import strategies as st
    from hypothesis.extra import numpy as hnp
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "mvsgeom.testing needs hypothesis, which is a test extra: pip install mvsgeom-atvsnet[test]"
    ) from exc

__all__ = [
    "CameraRig",
    "ScenePlane",
    "PlanarScene",
    "DEGENERATE_KINDS",
    "image_sizes",
    "intrinsics",
    "rotations",
    "camera_rigs",
    "near_identity_rigs",
    "degenerate_rigs",
    "planar_scenes",
    "piecewise_planar_scenes",
    "images",
    "projective_textures",
    "holes",
    "look_at",
    "exact_disparity",
    "projective_texture",
]

DEGENERATE_KINDS = (
    "facing_away",
    "pure_rotation",
    "zero_baseline",
    "huge_baseline",
    "source_behind_plane",
)


# ----------------------------------------------------------------------------------------------
# small NumPy geometry (float64)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` about ``axis`` (Kornia's axis-angle conversion)."""
    aa = torch.from_numpy(_unit(np.asarray(axis, float)) * float(angle))[None]
    return axis_angle_to_rotation_matrix(aa)[0].numpy()


def look_at(
    centre: np.ndarray, target: np.ndarray, down: np.ndarray, roll: float = 0.0
) -> np.ndarray:
    """World-to-camera ``(4, 4)`` of a camera at ``centre`` looking at ``target`` (``mvsgeom.look_at``).

    Args:
        centre: camera centre in world coordinates, ``(3,)``.
        target: point on the optical axis, ``(3,)``.
        down: approximate direction of the image's +y axis in world coordinates, ``(3,)``; must
            not be parallel to the viewing direction.
        roll: extra rotation about the optical axis, radians.

    Returns:
        ``cam_T_world`` as a float64 NumPy array (rows of R: camera x, y, z axes in world).

    Example:
        >>> T = look_at(np.zeros(3), np.array([0.0, 0.0, 5.0]), np.array([0.0, 1.0, 0.0]))
        >>> np.allclose(T, np.eye(4))
        True
    """

    def as_t(v):
        return torch.from_numpy(np.asarray(v, float))

    return _look_at_tensors(as_t(centre), as_t(target), down=as_t(down), roll=roll).numpy()


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _finite_floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def _unit_vectors(draw) -> np.ndarray:
    v = draw(
        st.tuples(*[_finite_floats(-1.0, 1.0)] * 3).filter(lambda t: sum(c * c for c in t) > 0.04)
    )
    return _unit(np.array(v, float))


def _tilted(draw, axis: np.ndarray, max_angle: float) -> np.ndarray:
    """``axis`` rotated by at most ``max_angle`` about a drawn perpendicular direction."""
    if max_angle <= 0:
        return axis.copy()
    other = draw(_unit_vectors())
    perp = other - np.dot(other, axis) * axis
    if np.linalg.norm(perp) < 1e-3:
        perp = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    angle = draw(_finite_floats(0.0, max_angle))
    return _axis_angle(np.cross(axis, _unit(perp)), angle) @ axis


# ----------------------------------------------------------------------------------------------
# primitives


def image_sizes(min_side: int = 4, max_side: int = 12) -> st.SearchStrategy[tuple[int, int]]:
    """Image sizes ``(H, W)`` with both sides in ``[min_side, max_side]``.

    Example:
        >>> from hypothesis import given, settings
        >>> @settings(max_examples=5)
        ... @given(size=image_sizes(5, 9))
        ... def test(size):
        ...     assert 5 <= size[0] <= 9
        >>> test()
    """
    side = st.integers(min_side, max_side)
    return st.tuples(side, side)


def _draw_K(draw, size: tuple[int, int], fov_deg: tuple[float, float], skew: bool) -> np.ndarray:
    H, W = size
    fov = math.radians(draw(_finite_floats(*fov_deg)))
    fx = 0.5 * W / math.tan(0.5 * fov)
    fy = fx * draw(_finite_floats(0.9, 1.1))
    cx = 0.5 * (W - 1) + draw(_finite_floats(-0.1, 0.1)) * W
    cy = 0.5 * (H - 1) + draw(_finite_floats(-0.1, 0.1)) * H
    s = draw(_finite_floats(-0.02, 0.02)) * fx if skew else 0.0
    return np.array([[fx, s, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


@st.composite
def intrinsics(
    draw,
    size: tuple[int, int] = (8, 10),
    batch_size: int = 1,
    *,
    fov_deg: tuple[float, float] = (45.0, 80.0),
    skew: bool = False,
) -> torch.Tensor:
    """Realistic pinhole intrinsics ``K (B, 3, 3)`` in pixels for an image of ``size = (H, W)``.

    The horizontal field of view is drawn in ``fov_deg``; ``fy = fx * U(0.9, 1.1)``; the principal
    point is within 10 % of the image centre ``((W - 1) / 2, (H - 1) / 2)``. Every batch item is
    drawn on its own.

    Args:
        size: image size ``(H, W)`` the intrinsics are for.
        batch_size: B.
        fov_deg: range of the horizontal field of view, degrees.
        skew: also draw a small skew ``K[0, 1]``.

    Example:
        >>> from hypothesis import given, settings
        >>> @settings(max_examples=5)
        ... @given(K=intrinsics((6, 8), batch_size=2))
        ... def test(K):
        ...     assert K.shape == (2, 3, 3) and (K[:, 2] == torch.tensor([0.0, 0.0, 1.0])).all()
        >>> test()
    """
    Ks = [_draw_K(draw, size, fov_deg, skew) for _ in range(batch_size)]
    return torch.from_numpy(np.stack(Ks))


@st.composite
def rotations(draw, max_angle: float = math.pi, batch_size: int = 1) -> torch.Tensor:
    """Rotation matrices ``(B, 3, 3)``: drawn axis, angle in ``[0, max_angle]``."""
    Rs = [
        _axis_angle(draw(_unit_vectors()), draw(_finite_floats(0.0, max_angle)))
        for _ in range(batch_size)
    ]
    return torch.from_numpy(np.stack(Rs))


# ----------------------------------------------------------------------------------------------
# camera rigs


@dataclass(frozen=True)
class CameraRig:
    """A batch of camera rigs, view 0 the reference.

    Attributes:
        K: intrinsics ``(B, V, 3, 3)``, each view's for its own image size.
        cam_T_world: world-to-camera ``(B, V, 4, 4)``.
        sizes: image size ``(H, W)`` of every view (shared by the batch).
        near, far: ``(B,)`` depth range (reference camera) of the region all views look at.
        target: ``(B, 3)`` world point all views look at (roughly).
        kind: ``"overlap"``, ``"near_identity"`` or a member of :data:`DEGENERATE_KINDS`.
    """

    K: torch.Tensor
    cam_T_world: torch.Tensor
    sizes: tuple[tuple[int, int], ...]
    near: torch.Tensor
    far: torch.Tensor
    target: torch.Tensor
    kind: str = "overlap"

    @property
    def batch_size(self) -> int:
        return self.K.shape[0]

    @property
    def num_views(self) -> int:
        return self.K.shape[1]

    def relative_pose(self, n: int, ref: int = 0) -> torch.Tensor:
        """``src_T_ref = T_n T_ref^-1`` ``(B, 4, 4)``, with the rigid inverse in float64."""
        T = self.cam_T_world.numpy()
        out = [
            np.eye(4) if np.array_equal(T[b, n], T[b, ref]) else T[b, n] @ _rigid_inverse(T[b, ref])
            for b in range(self.batch_size)
        ]
        return torch.from_numpy(np.stack(out))

    def pair(self, n: int = 1, ref: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(K_ref, K_src, src_T_ref)`` for the two-view ops, source view ``n``."""
        return self.K[:, ref].clone(), self.K[:, n].clone(), self.relative_pose(n, ref)

    def planes(self, num: int, margin: float = 1.0) -> torch.Tensor:
        """``(B, num)`` disparity planes uniform between ``1 / (far * margin)`` and ``margin / near``."""
        lo = 1.0 / (self.far * margin)
        hi = margin / self.near
        steps = torch.linspace(0.0, 1.0, num, dtype=torch.float64)
        return lo[:, None] + (hi - lo)[:, None] * steps[None]

    def subset(self, views: Sequence[int]) -> "CameraRig":
        """The rig restricted to ``views`` (in that order; put the reference first)."""
        idx = list(views)
        return CameraRig(
            self.K[:, idx], self.cam_T_world[:, idx], tuple(self.sizes[i] for i in idx),
            self.near, self.far, self.target, self.kind,
        )  # fmt: skip


def _source_sizes(draw, num_views, size, source_size, different_sizes, min_side, max_side):
    sizes = [size]
    for _ in range(num_views - 1):
        if source_size is not None:
            sizes.append(tuple(source_size))
        elif different_sizes:
            sizes.append(draw(image_sizes(min_side, max_side).filter(lambda s: s != size)))
        else:
            sizes.append(size)
    return tuple(sizes)


def _reference_view(draw):
    target = np.array(draw(st.tuples(*[_finite_floats(-1.0, 1.0)] * 3)))
    forward = draw(_unit_vectors())
    r = draw(_finite_floats(2.0, 6.0))
    centre = target - r * forward
    down = draw(_unit_vectors().filter(lambda v: abs(np.dot(v, forward)) < 0.9))
    return target, forward, r, centre, down


def _stack_rig(Ks, Ts, sizes, near, far, targets, kind) -> CameraRig:
    return CameraRig(
        K=torch.from_numpy(np.array(Ks)),
        cam_T_world=torch.from_numpy(np.array(Ts)),
        sizes=tuple(tuple(int(v) for v in s) for s in sizes),
        near=torch.tensor(near, dtype=torch.float64),
        far=torch.tensor(far, dtype=torch.float64),
        target=torch.from_numpy(np.array(targets)),
        kind=kind,
    )


@st.composite
def camera_rigs(
    draw,
    num_views: int = 2,
    batch_size: int = 1,
    *,
    size: tuple[int, int] | None = None,
    source_size: tuple[int, int] | None = None,
    different_sizes: bool = False,
    min_side: int = 4,
    max_side: int = 10,
    baseline: tuple[float, float] = (0.05, 0.3),
    same_intrinsics: bool = False,
    skew: bool = False,
) -> CameraRig:
    """Rigs of ``num_views`` cameras that all look at a common region, with parallax.

    A world point (the target) is drawn in ``[-1, 1]^3``; the reference camera sits at distance
    ``r ~ U(2, 6)`` from it along a drawn direction, with a drawn roll. Every source camera is the
    reference centre moved by a baseline of ``U(*baseline) * r`` in a drawn direction and looks at
    the target moved by up to ``0.1 r``, rolled by up to 0.2 rad: views overlap and the baseline
    gives parallax over the depth range ``[r / 2, 2 r]``. Intrinsics differ per view (unless
    ``same_intrinsics``) and belong to each view's own image size.

    Args:
        num_views: V >= 1, view 0 is the reference.
        batch_size: B; every item is an independent rig (sizes are shared).
        size: reference size ``(H, W)``; drawn in ``[min_side, max_side]`` if None.
        source_size: size of every source image; default the reference size, or drawn
            (different from the reference) with ``different_sizes``.
        different_sizes: draw each source size, different from the reference size.
        min_side, max_side: bounds for drawn sizes.
        baseline: range of ``|C_src - C_ref| / r``.
        same_intrinsics: one K for every view (requires equal sizes).
        skew: draw a small skew in K.

    Example:
        >>> from hypothesis import given, settings
        >>> @settings(max_examples=5)
        ... @given(rig=camera_rigs(num_views=3, different_sizes=True))
        ... def test(rig):
        ...     K_ref, K_src, src_T_ref = rig.pair(2)
        ...     assert rig.sizes[2] != rig.sizes[0]
        >>> test()
    """
    if num_views < 1:
        raise ValueError(f"num_views must be >= 1, got {num_views}")
    size = tuple(size) if size is not None else draw(image_sizes(min_side, max_side))
    sizes = _source_sizes(draw, num_views, size, source_size, different_sizes, min_side, max_side)
    Ks, Ts, near, far, targets = [], [], [], [], []
    for _ in range(batch_size):
        target, forward, r, c0, down = _reference_view(draw)
        roll = draw(_finite_floats(-math.pi, math.pi))
        T0 = look_at(c0, target, down, roll)
        K0 = _draw_K(draw, sizes[0], (45.0, 80.0), skew)
        views_K, views_T = [K0], [T0]
        for n in range(1, num_views):
            direction = draw(_unit_vectors())
            c = c0 + draw(_finite_floats(*baseline)) * r * direction
            aim = target + r * np.array(draw(st.tuples(*[_finite_floats(-0.1, 0.1)] * 3)))
            T = look_at(c, aim, T0[1, :3], draw(_finite_floats(-0.2, 0.2)))
            views_T.append(T)
            views_K.append(
                K0.copy() if same_intrinsics else _draw_K(draw, sizes[n], (45.0, 80.0), skew)
            )
        Ks.append(views_K)
        Ts.append(views_T)
        near.append(0.5 * r)
        far.append(2.0 * r)
        targets.append(target)
    return _stack_rig(Ks, Ts, sizes, near, far, targets, "overlap")


@st.composite
def near_identity_rigs(
    draw,
    num_views: int = 2,
    batch_size: int = 1,
    *,
    size: tuple[int, int] | None = None,
    max_perturbation: float = 1e-3,
    same_intrinsics: bool = True,
    min_side: int = 4,
    max_side: int = 10,
) -> CameraRig:
    """Source cameras within ``max_perturbation`` of the reference.

    Rotation angle <= ``max_perturbation`` rad, translation <= ``max_perturbation * r``; with
    ``same_intrinsics=False`` the source K is the reference K with each entry changed by a relative
    amount <= ``max_perturbation``. ``max_perturbation = 0`` is allowed (exact identity pose).

    Example:
        >>> from hypothesis import given, settings
        >>> @settings(max_examples=5)
        ... @given(rig=near_identity_rigs(max_perturbation=0.0))
        ... def test(rig):
        ...     assert torch.equal(rig.relative_pose(1)[0, :3, :3], torch.eye(3, dtype=torch.float64))
        >>> test()
    """
    size = tuple(size) if size is not None else draw(image_sizes(min_side, max_side))
    Ks, Ts, near, far, targets = [], [], [], [], []
    for _ in range(batch_size):
        target, forward, r, c0, down = _reference_view(draw)
        T0 = look_at(c0, target, down, draw(_finite_floats(-math.pi, math.pi)))
        K0 = _draw_K(draw, size, (45.0, 80.0), False)
        vK, vT = [K0], [T0]
        for _n in range(1, num_views):
            eps = draw(_finite_floats(0.0, max_perturbation)) if max_perturbation > 0 else 0.0
            dR = _axis_angle(draw(_unit_vectors()), eps) if eps > 0 else np.eye(3)
            dT = np.eye(4)
            dT[:3, :3] = dR
            dT[:3, 3] = eps * r * draw(_unit_vectors()) if eps > 0 else 0.0
            vT.append(dT @ T0)  # src_T_ref = dT exactly when eps = 0
            if same_intrinsics or eps == 0:
                vK.append(K0.copy())
            else:
                jitter = np.array(draw(st.tuples(*[_finite_floats(-1.0, 1.0)] * 4))) * eps
                K = K0.copy()
                K[0, 0] *= 1 + jitter[0]
                K[1, 1] *= 1 + jitter[1]
                K[0, 2] += jitter[2] * size[1]
                K[1, 2] += jitter[3] * size[0]
                vK.append(K)
        Ks.append(vK)
        Ts.append(vT)
        near.append(0.5 * r)
        far.append(2.0 * r)
        targets.append(target)
    return _stack_rig(Ks, Ts, (size,) * num_views, near, far, targets, "near_identity")


@st.composite
def degenerate_rigs(
    draw,
    kind: str | None = None,
    batch_size: int = 1,
    *,
    size: tuple[int, int] | None = None,
    min_side: int = 4,
    max_side: int = 10,
) -> CameraRig:
    """Two-view rigs that are degenerate on purpose (``rig.kind`` says which):

    * ``"facing_away"``: the source looks the opposite way (rotated by pi about its y axis), its
      centre within ``near / 4`` of the reference: every point at depth >= near (and every plane
      at infinity) is behind it.
    * ``"pure_rotation"``: same centre, rotated by up to 0.3 rad (all planes give the same warp).
    * ``"zero_baseline"``: the identical pose (``src_T_ref = I``), other intrinsics.
    * ``"huge_baseline"``: the source is ``1e4 .. 1e7 * r`` away, looking at the target.
    * ``"source_behind_plane"``: the source moved forward along the reference axis to a depth
      ``s`` in ``(near, far)``: planes nearer than ``s`` are behind it, farther ones in front.

    Args:
        kind: one of :data:`DEGENERATE_KINDS`, or None to draw one.
    """
    kind = kind if kind is not None else draw(st.sampled_from(DEGENERATE_KINDS))
    if kind not in DEGENERATE_KINDS:
        raise ValueError(f"kind must be one of {DEGENERATE_KINDS}, got {kind!r}")
    size = tuple(size) if size is not None else draw(image_sizes(min_side, max_side))
    Ks, Ts, near, far, targets = [], [], [], [], []
    for _ in range(batch_size):
        target, forward, r, c0, down = _reference_view(draw)
        T0 = look_at(c0, target, down, draw(_finite_floats(-math.pi, math.pi)))
        R0 = T0[:3, :3]
        K0 = _draw_K(draw, size, (45.0, 80.0), False)
        K1 = _draw_K(draw, size, (45.0, 80.0), False)
        if kind == "facing_away":
            c = c0 + draw(_finite_floats(0.0, 0.125)) * r * draw(_unit_vectors())
            R = np.diag([-1.0, 1.0, -1.0]) @ R0
            T1 = np.eye(4)
            T1[:3, :3] = R
            T1[:3, 3] = -R @ c
        elif kind == "pure_rotation":
            R = _axis_angle(draw(_unit_vectors()), draw(_finite_floats(1e-3, 0.3))) @ R0
            T1 = np.eye(4)
            T1[:3, :3] = R
            T1[:3, 3] = -R @ c0
        elif kind == "zero_baseline":
            T1 = T0.copy()
        elif kind == "huge_baseline":
            scale = 10.0 ** draw(_finite_floats(4.0, 7.0))
            away = draw(_unit_vectors())
            c = target - scale * r * away
            T1 = look_at(
                c, target, draw(_unit_vectors().filter(lambda v: abs(np.dot(v, away)) < 0.9))
            )
        else:  # source_behind_plane
            s = draw(_finite_floats(0.6, 1.8)) * r
            c = c0 + s * forward
            R = _axis_angle(draw(_unit_vectors()), draw(_finite_floats(0.0, 0.05))) @ R0
            T1 = np.eye(4)
            T1[:3, :3] = R
            T1[:3, 3] = -R @ c
        Ks.append([K0, K1])
        Ts.append([T0, T1])
        near.append(0.5 * r)
        far.append(2.0 * r)
        targets.append(target)
    return _stack_rig(Ks, Ts, (size, size), near, far, targets, kind)


# ----------------------------------------------------------------------------------------------
# scenes


@dataclass(frozen=True)
class ScenePlane:
    """A plane ``normal . X = offset`` in world coordinates, optionally bounded.

    Attributes:
        normal: unit normals ``(B, 3)``.
        offset: ``(B,)``.
        bounds: half-spaces ``m . X <= e`` as pairs ``(m (B, 3), e (B,))`` that a point must satisfy
            to be on the (bounded) plane; empty for an unbounded plane.
    """

    normal: torch.Tensor
    offset: torch.Tensor
    bounds: tuple[tuple[torch.Tensor, torch.Tensor], ...] = ()


def _pixel_rays(K: np.ndarray, T: np.ndarray, size: tuple[int, int]):
    """Centre ``(3,)`` and world ray directions ``(H, W, 3)`` with camera-z component 1."""
    H, W = size
    cam = pixel_rays(torch.from_numpy(np.asarray(K, float))[None], H, W)[0].numpy().reshape(H, W, 3)
    R, t = T[:3, :3], T[:3, 3]
    return -R.T @ t, cam @ R  # world direction = R^T cam


def _as_plane(plane: ScenePlane, b: int) -> Plane:
    n = plane.normal[b].double()
    other = torch.tensor(
        [1.0, 0.0, 0.0] if abs(float(n[0])) < 0.9 else [0.0, 1.0, 0.0], dtype=n.dtype
    )
    e1 = torch.linalg.cross(n, other)
    e1 = e1 / e1.norm()
    frame = torch.stack([e1, torch.linalg.cross(n, e1), n], 1)
    return Plane(
        n * plane.offset[b].double(),
        frame,
        tuple((m[b].double(), float(e[b])) for m, e in plane.bounds),
    )


def exact_disparity(
    K: torch.Tensor, cam_T_world: torch.Tensor, size: tuple[int, int], planes: Sequence[ScenePlane]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact disparity map of a piecewise-planar scene seen by one camera per batch item.

    Each pixel's ray ``X(z) = C + z r`` (``z`` the depth along the optical axis) is intersected
    with every plane by the renderer (``mvsgeom.synthetic.render.cast_rays``, bounded ``Plane``
    primitives); hits with ``z > 0`` inside the plane's bounds compete and the nearest wins.

    Args:
        K: ``(B, 3, 3)``.
        cam_T_world: ``(B, 4, 4)``.
        size: ``(H, W)``.
        planes: the scene.

    Returns:
        ``disparity (B, 1, H, W)`` float64 (``1 / z`` of the nearest hit, 0 where nothing is hit)
        and ``index (B, 1, H, W)`` int64 (which plane, -1 for none).

    Example:
        >>> K = torch.tensor([[[4.0, 0, 2], [0, 4.0, 2], [0, 0, 1]]], dtype=torch.float64)
        >>> wall = ScenePlane(torch.tensor([[0.0, 0, 1]]), torch.tensor([2.0]))
        >>> d, i = exact_disparity(K, torch.eye(4, dtype=torch.float64)[None], (5, 5), [wall])
        >>> bool((d == 0.5).all())
        True
    """
    disp, index = [], []
    for b in range(K.shape[0]):  # one ray cast (``mvsgeom.synthetic.render.cast_rays``) per item
        hits = cast_rays(
            [_as_plane(pl, b) for pl in planes],
            K[b : b + 1].double(),
            cam_T_world[b : b + 1].double(),
            *size,
        )
        seen = hits.obj >= 0
        disp.append(
            torch.where(seen, 1 / torch.where(seen, hits.depth, torch.ones_like(hits.depth)), 0.0)
        )
        index.append(hits.obj)
    return torch.stack(disp), torch.stack(index)


@dataclass(frozen=True)
class PlanarScene:
    """A piecewise-planar scene and its exact disparity in every view of a rig: what
    :func:`planar_scenes` and :func:`piecewise_planar_scenes` draw (a test fixture of planes and
    maps per view, each view at its own size; the library's scene type is :class:`mvsgeom.Scene`).

    Attributes:
        rig: the cameras.
        planes: the scene's planes (the first is the unbounded background).
        disparity: per view ``(B, 1, H_v, W_v)`` float64 exact disparity, 0 = no estimate.
        plane_index: per view ``(B, 1, H_v, W_v)`` int64, which plane each pixel sees (-1 none).
    """

    rig: CameraRig
    planes: tuple[ScenePlane, ...]
    disparity: tuple[torch.Tensor, ...]
    plane_index: tuple[torch.Tensor, ...]

    def stacked_disparity(self) -> torch.Tensor:
        """``(B, V, 1, H, W)`` (all views must have the same size), for ``visual_hull``."""
        if len(set(self.rig.sizes)) != 1:
            raise ValueError(f"views have different sizes {self.rig.sizes}")
        return torch.stack(self.disparity, 1)

    def points(self, view: int) -> tuple[torch.Tensor, torch.Tensor]:
        """World points ``(B, H, W, 3)`` seen by ``view`` and their validity ``(B, H, W)``."""
        out = []
        for b in range(self.rig.batch_size):
            C, rays = _pixel_rays(
                self.rig.K[b, view].numpy(),
                self.rig.cam_T_world[b, view].numpy(),
                self.rig.sizes[view],
            )
            d = self.disparity[view][b, 0].numpy()
            z = np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
            out.append(C + z[..., None] * rays)
        return torch.from_numpy(np.stack(out)), self.disparity[view][:, 0] > 0

    def render(self, view: int, texture: Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
        """Image ``(B, C, H, W)`` of ``view``: ``texture(points (B, H, W, 3)) -> (B, H, W, C)``
        at the visible scene point of each pixel, 0 where nothing is seen."""
        X, ok = self.points(view)
        img = texture(X) * ok[..., None]
        return img.permute(0, 3, 1, 2).contiguous()


def _scene(rig: CameraRig, planes: Sequence[ScenePlane]) -> PlanarScene:
    disp, index = [], []
    for v in range(rig.num_views):
        d, i = exact_disparity(rig.K[:, v], rig.cam_T_world[:, v], rig.sizes[v], planes)
        disp.append(d)
        index.append(i)
    return PlanarScene(rig, tuple(planes), tuple(disp), tuple(index))


def _draw_plane(
    draw, rig: CameraRig, b: int, towards: float, fronto_parallel: bool, max_tilt: float
):
    T0 = rig.cam_T_world[b, 0].numpy()
    forward = T0[2, :3]
    c0 = -T0[:3, :3].T @ T0[:3, 3]
    target = rig.target[b].numpy()
    r = float(np.linalg.norm(target - c0))
    normal = forward.copy() if fronto_parallel else _tilted(draw, forward, max_tilt)
    jitter = np.array(draw(st.tuples(*[_finite_floats(-0.15, 0.15)] * 3))) * r
    point = target + jitter - towards * r * forward
    return normal, float(normal @ point), point, r


def _stack_plane(normals, offsets, bounds=None) -> ScenePlane:
    nb = ()
    if bounds:
        nb = tuple(
            (
                torch.from_numpy(np.stack([bb[j][0] for bb in bounds])),
                torch.tensor([bb[j][1] for bb in bounds]),
            )
            for j in range(len(bounds[0]))
        )
    return ScenePlane(
        torch.from_numpy(np.stack(normals)), torch.tensor(offsets, dtype=torch.float64), nb
    )


@st.composite
def planar_scenes(
    draw,
    rigs: st.SearchStrategy[CameraRig] | None = None,
    *,
    fronto_parallel: bool = False,
    max_tilt: float = 0.6,
) -> PlanarScene:
    """One unbounded plane ``n . X = c`` in front of every camera of a drawn rig, exact maps.

    The plane passes within ``0.15 r`` of the rig's target; its normal is the reference optical
    axis tilted by up to ``max_tilt`` rad (``fronto_parallel=True``: exactly the reference axis,
    so the reference map is constant and every view's map rescaled into the reference frame is
    that same constant).

    Args:
        rigs: strategy for the cameras (default ``camera_rigs()``).
        fronto_parallel: plane parallel to the reference image plane.
        max_tilt: largest angle between the normal and the reference axis.

    Example:
        >>> from hypothesis import given, settings
        >>> @settings(max_examples=5)
        ... @given(scene=planar_scenes(camera_rigs(num_views=2), fronto_parallel=True))
        ... def test(scene):
        ...     d = scene.disparity[0]
        ...     assert torch.allclose(d, d.flatten()[0].expand_as(d))
        >>> test()
    """
    rig = draw(rigs if rigs is not None else camera_rigs())
    normals, offsets = [], []
    for b in range(rig.batch_size):
        n, c, _, _ = _draw_plane(draw, rig, b, 0.0, fronto_parallel, max_tilt)
        normals.append(n)
        offsets.append(c)
    return _scene(rig, [_stack_plane(normals, offsets)])


@st.composite
def piecewise_planar_scenes(
    draw,
    rigs: st.SearchStrategy[CameraRig] | None = None,
    *,
    num_patches: tuple[int, int] = (1, 3),
    fronto_parallel: bool = False,
    max_tilt: float = 0.6,
) -> PlanarScene:
    """An unbounded background plane plus 1-3 bounded planar patches (parallelograms) in front
    of it, nearer to the cameras: depth discontinuities and occlusions, exact maps in every view
    (nearest visible plane per pixel; ``scene.plane_index`` tells which).

    Patches are centred between ``0.1 r`` and ``0.35 r`` in front of the target, with half sides
    ``U(0.1, 0.4) r``. ``fronto_parallel=True`` makes every plane parallel to the reference image
    plane (then each view's rescaled map is piecewise constant, which makes nearest sampling exact
    wherever the sampled pixel sees the same plane).
    """
    rig = draw(rigs if rigs is not None else camera_rigs())
    k = draw(st.integers(*num_patches))
    bg_n, bg_c = [], []
    patches = [([], [], []) for _ in range(k)]
    for b in range(rig.batch_size):
        n, c, _, _ = _draw_plane(draw, rig, b, 0.0, fronto_parallel, max_tilt)
        bg_n.append(n)
        bg_c.append(c)
        for j in range(k):
            towards = draw(_finite_floats(0.1, 0.35))
            n, c, point, r = _draw_plane(draw, rig, b, towards, fronto_parallel, max_tilt)
            a = _unit(np.cross(n, draw(_unit_vectors().filter(lambda v: abs(np.dot(v, n)) < 0.95))))
            e = np.cross(n, a)
            h1, h2 = draw(_finite_floats(0.1, 0.4)) * r, draw(_finite_floats(0.1, 0.4)) * r
            bounds = [
                (a, float(a @ point) + h1), (-a, float(-a @ point) + h1),
                (e, float(e @ point) + h2), (-e, float(-e @ point) + h2),
            ]  # fmt: skip
            patches[j][0].append(n)
            patches[j][1].append(c)
            patches[j][2].append(bounds)
    planes = [_stack_plane(bg_n, bg_c)] + [_stack_plane(n, c, bd) for n, c, bd in patches]
    return _scene(rig, planes)


# ----------------------------------------------------------------------------------------------
# images, textures, holes


def images(
    batch_size: int, channels: int, size: tuple[int, int], *, lo: float = -1.0, hi: float = 1.0
) -> st.SearchStrategy[torch.Tensor]:
    """Feature maps ``(B, C, H, W)`` float64 with every value drawn in ``[lo, hi]``."""
    shape = (batch_size, channels, *size)
    return hnp.arrays(np.float64, shape, elements=_finite_floats(lo, hi)).map(torch.from_numpy)


def projective_texture(
    K: torch.Tensor, cam_T_world: torch.Tensor, weights: torch.Tensor
) -> Callable:
    """A texture that is *affine in one camera's pixel coordinates*: ``weights @ (x, y, 1)``.

    Rendered into that camera the image is exactly affine in the pixel grid, so bilinear sampling
    of it is exact: warping that view onto another by the exact disparity reproduces the other
    view's rendering to rounding, which makes photometric errors vanish exactly.

    Args:
        K: ``(B, 3, 3)`` of the camera the texture is affine in.
        cam_T_world: ``(B, 4, 4)`` of that camera.
        weights: ``(B, C, 3)``.

    Returns:
        ``texture(points (B, H, W, 3)) -> (B, H, W, C)`` (points behind that camera give 0).
    """

    def texture(X: torch.Tensor) -> torch.Tensor:
        R, t = cam_T_world[:, None, None, :3, :3], cam_T_world[:, None, None, :3, 3]
        cam = (R @ X[..., None])[..., 0] + t
        h = (K[:, None, None] @ cam[..., None])[..., 0]
        z = h[..., 2:3]
        uv1 = torch.cat([h[..., :2] / torch.where(z > 0, z, 1.0), torch.ones_like(z)], -1)
        out = (weights[:, None, None] @ uv1[..., None])[..., 0]
        return torch.where(z > 0, out, 0.0)

    return texture


@st.composite
def projective_textures(draw, rig: CameraRig, view: int = 1, channels: int = 2) -> Callable:
    """:func:`projective_texture` in ``rig``'s view ``view`` with drawn weights: per channel
    ``a x + b y + c`` with ``a, b`` in ``[-1, 1] / max(H, W)`` and ``c`` in ``[-1, 1]``."""
    H, W = rig.sizes[view]
    B = rig.batch_size
    slope = hnp.arrays(np.float64, (B, channels, 2), elements=_finite_floats(-1.0, 1.0))
    bias = hnp.arrays(np.float64, (B, channels, 1), elements=_finite_floats(-1.0, 1.0))
    w = np.concatenate([draw(slope) / max(H, W), draw(bias)], -1)
    return projective_texture(rig.K[:, view], rig.cam_T_world[:, view], torch.from_numpy(w))


_BAD_VALUES = (0.0, -0.5, -1e-12, float("nan"), float("inf"), float("-inf"))


@st.composite
def holes(
    draw, disparity: torch.Tensor, *, min_fraction: float = 0.0, max_fraction: float = 0.5
) -> torch.Tensor:
    """A copy of a disparity map with a drawn set of pixels replaced by "no estimate" values
    (0, negative, NaN, +inf, -inf), each hole's value drawn.

    Args:
        disparity: any shape.
        min_fraction, max_fraction: share of pixels to punch (drawn in between).
    """
    n = disparity.numel()
    frac = draw(_finite_floats(min_fraction, max_fraction))
    count = int(round(frac * n))
    idx = (
        draw(st.lists(st.integers(0, n - 1), min_size=count, max_size=count, unique=True))
        if count
        else []
    )
    vals = draw(st.lists(st.sampled_from(_BAD_VALUES), min_size=len(idx), max_size=len(idx)))
    out = disparity.clone().reshape(-1)
    for i, v in zip(idx, vals):
        out[i] = v
    return out.reshape(disparity.shape)
