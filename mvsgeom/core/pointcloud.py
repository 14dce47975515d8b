"""Point-cloud evaluation (ETH3D accuracy / completeness / F1) and nearest-neighbour search.

Convention (ETH3D's definitions, at each tolerance ``tau``, in the clouds' units):

* accuracy = share of reconstructed points within ``tau`` of the nearest ground-truth point;
* completeness = share of ground-truth points within ``tau`` of the nearest reconstructed point;
* F1 = their harmonic mean ``2 a c / (a + c)`` (0 when both are 0).

"Within" is ``distance <= tau``. An empty cloud on either side gives 0 everywhere (no NaN).
This is the plain point-to-point form of the ETH3D score. The official ETH3D tool also drops
reconstructed points in space that the laser scan never observed and weights points by voxel
cells (to undo density differences); numbers from it are comparable but not identical.

Nearest-neighbour search: ``backend="kdtree"`` uses :class:`scipy.spatial.cKDTree` (the
optional extra ``mvsgeom-atvsnet[fusion]``): a maintained, exact, float64 KD-tree that queries
millions of points in seconds on a CPU, with a distance bound that prunes the search when
only ``distance <= max(tolerances)`` matters. ``backend="torch"`` is a chunked brute force in
torch (any device, no extra dependency), ``O(N M)``: in float64 on centred clouds, the
matrix-product form of the distance picks the neighbour (to ~1e-8 of the clouds' extent) and
its distance is then computed directly. Right for small clouds or on a GPU; on one CPU core,
50 000 x 60 000 points take tens of seconds where the KD-tree takes half a second.
``"auto"`` takes the KD-tree when SciPy is installed and ``N * M`` is large, else torch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from .checks import ShapeError, check_choice

__all__ = ["nearest_distances", "pointcloud_metrics"]

_AUTO_PAIRS = 1 << 22  # above this many point pairs, "auto" prefers the KD-tree
_CHUNK_PAIRS = 1 << 24  # brute-force working set (pairs per chunk)


def _as_points(x, name: str) -> torch.Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    if not isinstance(x, torch.Tensor):
        raise ShapeError(f"{name}: expected a torch.Tensor or numpy array, got {type(x).__name__}")
    if x.ndim != 2 or x.shape[1] != 3:
        raise ShapeError(f"{name}: expected shape (N, 3), got {tuple(x.shape)}")
    if not x.is_floating_point():
        x = x.to(torch.get_default_dtype())
    bad = int((~torch.isfinite(x).all(1)).sum())
    if bad:
        raise ValueError(
            f"{name}: {bad} of {x.shape[0]} points have NaN or inf coordinates; "
            f"drop them first, e.g. {name}[torch.isfinite({name}).all(1)]"
        )
    return x


def _have_scipy() -> bool:
    try:
        import scipy.spatial  # noqa: F401
    except ImportError:
        return False
    return True


def nearest_distances(
    query: torch.Tensor,
    reference: torch.Tensor,
    *,
    backend: str = "auto",
    max_distance: float = math.inf,
    workers: int = 1,
) -> torch.Tensor:
    """Distance from every query point to its nearest reference point.

    Args:
        query: ``(N, 3)`` points (tensor or numpy array).
        reference: ``(M, 3)`` points.
        backend: ``"auto"``, ``"kdtree"`` (SciPy) or ``"torch"`` (chunked brute force).
        max_distance: distances above this may be reported as ``inf`` (lets the KD-tree
            prune; the torch backend returns exact distances regardless).
        workers: KD-tree query threads (``-1``: all cores).

    Returns:
        ``(N,)`` distances in ``query``'s dtype and device; ``inf`` where ``M = 0``.

    Raises:
        ValueError: for points with NaN or inf coordinates (refused, not filtered: a
            distance to an undefined point has no meaning), naming the argument.

    Example:
        >>> q = torch.tensor([[0.0, 0, 0], [1, 1, 1]])
        >>> nearest_distances(q, torch.tensor([[0.0, 0, 1]]), backend="torch")
        tensor([1.0000, 1.4142])
    """
    q = _as_points(query, "query")
    r = _as_points(reference, "reference")
    check_choice("backend", backend, ("auto", "kdtree", "torch"))
    if not (isinstance(max_distance, (int, float)) and max_distance > 0):
        raise ValueError(f"max_distance: expected a number > 0, got {max_distance!r}")
    N, M = q.shape[0], r.shape[0]
    if N == 0 or M == 0:
        return torch.full((N,), math.inf, dtype=q.dtype, device=q.device)
    if backend == "auto":
        backend = "kdtree" if N * M > _AUTO_PAIRS and _have_scipy() else "torch"
    if backend == "kdtree":
        if not _have_scipy():
            raise ImportError(
                "backend='kdtree' needs SciPy: pip install 'mvsgeom-atvsnet[fusion]' (or scipy)"
            )
        return _kdtree(q, r, max_distance, workers)
    return _brute(q, r.to(device=q.device, dtype=q.dtype))


def _kdtree(q: torch.Tensor, r: torch.Tensor, max_distance: float, workers: int) -> torch.Tensor:
    from scipy.spatial import cKDTree

    rn = r.detach().cpu().double().numpy()
    qn = q.detach().cpu().double().numpy()
    tree = cKDTree(rn)
    bound = math.inf if math.isinf(max_distance) else max_distance * (1 + 1e-9) + 1e-300
    dist, _ = tree.query(qn, k=1, distance_upper_bound=bound, workers=workers)
    return torch.from_numpy(dist).to(dtype=q.dtype, device=q.device)


def _brute(q: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    # float64, clouds centred on the reference's centroid; the matrix-product form of the
    # distance (fast, BLAS) picks the neighbour, whose distance is then computed directly
    c = r.double().mean(0)
    q64, r64 = q.double() - c, r.double() - c
    chunk = max(1, _CHUNK_PAIRS // r.shape[0])
    out = []
    for s in range(0, q.shape[0], chunk):
        qs = q64[s : s + chunk]
        idx = torch.cdist(qs, r64, compute_mode="use_mm_for_euclid_dist").argmin(1)
        out.append((qs - r64[idx]).norm(dim=1))
    return torch.cat(out).to(q.dtype)


def pointcloud_metrics(
    points: torch.Tensor,
    gt_points: torch.Tensor,
    tolerances: Sequence[float] = (0.02, 0.05, 0.1),
    *,
    backend: str = "auto",
    workers: int = 1,
) -> dict[float, dict[str, float]]:
    """ETH3D-style accuracy, completeness and F1 of a reconstruction against a GT cloud.

    Args:
        points: ``(N, 3)`` reconstructed points (e.g. :attr:`FusedCloud.points`).
        gt_points: ``(M, 3)`` ground-truth points, same units (ETH3D: metres).
        tolerances: distances ``tau`` (ETH3D: 0.01, 0.02, 0.05, 0.1, 0.2, 0.5 m).
        backend: nearest-neighbour backend, see :func:`nearest_distances`.
        workers: KD-tree threads.

    Returns:
        ``{tau: {"accuracy": a, "completeness": c, "f1": f}}``, fractions in ``[0, 1]``.

    Raises:
        ValueError: for points with NaN or inf coordinates in either cloud (refused, not
            silently filtered, since dropping them would change both fractions), naming
            the argument.

    Example:
        >>> gt = torch.tensor([[0.0, 0, 0], [1, 0, 0]])
        >>> m = pointcloud_metrics(torch.tensor([[0.0, 0, 0.01]]), gt, (0.02,))
        >>> m[0.02]
        {'accuracy': 1.0, 'completeness': 0.5, 'f1': 0.6666666666666666}
    """
    p = _as_points(points, "points")
    g = _as_points(gt_points, "gt_points")
    taus = [float(t) for t in tolerances]
    if not taus or any(not (t > 0 and math.isfinite(t)) for t in taus):
        raise ValueError(f"tolerances: expected positive finite numbers, got {tuple(tolerances)!r}")
    bound = max(taus)
    d_acc = nearest_distances(p, g, backend=backend, max_distance=bound, workers=workers)
    d_com = nearest_distances(g, p, backend=backend, max_distance=bound, workers=workers)
    out = {}
    for t in taus:
        a = float((d_acc <= t).double().mean()) if p.shape[0] and g.shape[0] else 0.0
        c = float((d_com <= t).double().mean()) if p.shape[0] and g.shape[0] else 0.0
        f = 2 * a * c / (a + c) if a + c > 0 else 0.0
        out[t] = {"accuracy": a, "completeness": c, "f1": f}
    return out
