"""A slow, obviously correct float64 reference for mvsgeom, written from docs/conventions.md.

Every function here loops over batch items, planes and pixels in plain Python and does the
per-pixel math of ``docs/conventions.md`` on scalar tensors (so that autograd gives reference
gradients). Nothing here imports mvsgeom. Keep inputs tiny (a few hundred pixels x planes).

Conventions (docs/conventions.md):

* reference pixel ``u = (x, y, 1)``, integer pixel centres;
* ``h = A u + d b`` with ``A = K_src R K_ref^-1`` and ``b = K_src t`` for ``src_T_ref = [R | t]``;
  the source pixel is ``(h_x / h_z, h_y / h_z)``, in front iff ``h_z > 0``, source disparity
  ``d / h_z``;
* sampling with ``align_corners=True`` semantics: the sample point ``(x, y)`` indexes pixel centres
  directly; bilinear weights the 4 neighbours and is in bounds iff ``0 <= x <= W - 1`` and
  ``0 <= y <= H - 1``; nearest reads pixel ``(round(x), round(y))`` (half to even, as
  ``grid_sample``) and is in bounds iff that pixel exists: ``-0.5 <= x < W - 0.5`` (same in y);
* a disparity *map* entry is an estimate iff it is finite and ``> 0``; a map sampled bilinearly is
  valid only where every neighbour with a non-zero weight is an estimate;
* invalid outputs are exactly 0.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "relative_pose",
    "scale_intrinsics",
    "disparity_planes",
    "disparity_planes_from_depth",
    "project_point",
    "project_disparity",
    "sample_point",
    "sample_map_point",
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
    "pose_from_params",
    "pose_to_params",
    "K_from_params",
    "K_to_params",
]


# ----------------------------------------------------------------------------------------------
# cameras and planes


def relative_pose(ref_T_world: torch.Tensor, src_T_world: torch.Tensor) -> torch.Tensor:
    """``src_T_ref = src_T_world @ inverse(ref_T_world)`` (general 4x4 inverse)."""
    return src_T_world @ torch.linalg.inv(ref_T_world)


def scale_intrinsics(K: torch.Tensor, scale_x: float, scale_y: float | None = None) -> torch.Tensor:
    """Area rule ``x' = s (x + 0.5) - 0.5`` applied to the pixel map ``K``."""
    sy = scale_x if scale_y is None else scale_y
    S = torch.tensor(
        [[scale_x, 0.0, 0.5 * scale_x - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]],
        dtype=K.dtype,
    )
    return S @ K


def disparity_planes(d_min, interval, num: int, batch: int = 1) -> torch.Tensor:
    rows = []
    for b in range(batch):
        dm = float(d_min[b]) if torch.is_tensor(d_min) else float(d_min)
        iv = float(interval[b]) if torch.is_tensor(interval) else float(interval)
        rows.append([dm + i * iv for i in range(num)])
    return torch.tensor(rows, dtype=torch.float64)


def disparity_planes_from_depth(depth_min, depth_max, num: int, batch: int = 1) -> torch.Tensor:
    rows = []
    for b in range(batch):
        zn = float(depth_min[b]) if torch.is_tensor(depth_min) else float(depth_min)
        zf = float(depth_max[b]) if torch.is_tensor(depth_max) else float(depth_max)
        lo, hi = 1.0 / zf, 1.0 / zn
        rows.append([lo + (hi - lo) * i / (num - 1) for i in range(num)] if num > 1 else [lo])
    return torch.tensor(rows, dtype=torch.float64)


# ----------------------------------------------------------------------------------------------
# the one projection


def _terms(K_ref: torch.Tensor, K_src: torch.Tensor, src_T_ref: torch.Tensor):
    """``A = K_src R K_ref^-1`` and ``b = K_src t`` of one batch item, as nested lists of scalars."""
    R = src_T_ref[:3, :3]
    t = src_T_ref[:3, 3]
    A = K_src @ R @ torch.linalg.inv(K_ref)
    b = K_src @ t
    return [[A[i, j] for j in range(3)] for i in range(3)], [b[i] for i in range(3)]


def project_point(x: float, y: float, d, A, b):
    """``h = A (x, y, 1) + d b`` for one pixel; returns ``(h_x, h_y, h_z)`` scalars."""
    return tuple(A[i][0] * x + A[i][1] * y + A[i][2] + d * b[i] for i in range(3))


def _val(x) -> float:
    """Python float of a scalar (tensor or not), without touching autograd."""
    return float(x.detach()) if torch.is_tensor(x) else float(x)


def _is_hypothesis(d) -> bool:
    """A plane / per-pixel hypothesis is usable iff finite and ``>= 0`` (0: plane at infinity)."""
    v = _val(d)
    return math.isfinite(v) and v >= 0.0


def _is_estimate(d) -> bool:
    v = _val(d)
    return math.isfinite(v) and v > 0.0


def project_disparity(disparity, K_ref, K_src, src_T_ref, *, size=None):
    """Loop version of ``project_disparity``.

    Returns ``xy (B, D, H, W, 2)``, ``disparity_src (B, D, H, W)``, ``in_front (B, D, H, W)``; where
    not in front, ``xy`` and ``disparity_src`` are 0.
    """
    per_pixel = disparity.dim() == 4
    B, D = disparity.shape[:2]
    H, W = disparity.shape[2:] if per_pixel else size
    xy_all, ds_all, front_all = [], [], []
    for bi in range(B):
        A, b = _terms(K_ref[bi], K_src[bi], src_T_ref[bi])
        for i in range(D):
            for y in range(H):
                for x in range(W):
                    d = disparity[bi, i, y, x] if per_pixel else disparity[bi, i]
                    hx, hy, hz = project_point(x, y, d, A, b) if _is_hypothesis(d) else (0, 0, 0)
                    if _val(hz) > 0:
                        xy_all.append(torch.stack([hx / hz, hy / hz]))
                        ds_all.append(d / hz)
                        front_all.append(True)
                    else:
                        xy_all.append(torch.zeros(2, dtype=disparity.dtype))
                        ds_all.append(torch.zeros((), dtype=disparity.dtype))
                        front_all.append(False)
    xy = torch.stack(xy_all).reshape(B, D, H, W, 2)
    ds = torch.stack(ds_all).reshape(B, D, H, W)
    front = torch.tensor(front_all).reshape(B, D, H, W)
    return xy, ds, front


# ----------------------------------------------------------------------------------------------
# sampling


def _neighbours(img: torch.Tensor, px, py, mode: str):
    """``[(weight, row, col)]`` of the pixels a sample at ``(px, py)`` reads, or None out of bounds."""
    H, W = img.shape[-2:]
    fx, fy = _val(px), _val(py)
    if not (math.isfinite(fx) and math.isfinite(fy)):
        return None
    if mode == "nearest":
        # the sample reads the pixel it rounds to: in bounds iff that pixel exists
        if not (-0.5 <= fx < W - 0.5 and -0.5 <= fy < H - 0.5):
            return None
        c = int(torch.round(torch.tensor(fx, dtype=torch.float64)))
        r = int(torch.round(torch.tensor(fy, dtype=torch.float64)))
        return [(1.0, r, c)]
    if mode != "bilinear":
        raise ValueError(mode)
    if not (0.0 <= fx <= W - 1 and 0.0 <= fy <= H - 1):
        return None
    x0, y0 = math.floor(fx), math.floor(fy)
    ax, ay = px - x0, py - y0  # keep autograd through the coordinates
    out = []
    for c, wx in ((x0, 1 - ax), (x0 + 1, ax)):
        for r, wy in ((y0, 1 - ay), (y0 + 1, ay)):
            w = wx * wy
            if _val(w) != 0.0 and 0 <= c < W and 0 <= r < H:
                out.append((w, r, c))
    return out


def sample_point(img: torch.Tensor, px, py, mode: str = "bilinear"):
    """Sample ``img (C, H, W)`` at pixel ``(px, py)``; returns ``(value (C,), valid)``."""
    nb = _neighbours(img, px, py, mode)
    if nb is None:
        return torch.zeros(img.shape[0], dtype=img.dtype), False
    val = torch.zeros(img.shape[0], dtype=img.dtype)
    for w, r, c in nb:
        val = val + w * img[:, r, c]
    return val, True


def sample_map_point(dmap: torch.Tensor, valid: torch.Tensor, px, py, mode: str = "nearest"):
    """Sample a map ``dmap (H, W)`` with validity ``valid (H, W)`` at ``(px, py)``.

    Valid only where the point is in bounds and every neighbour it reads is valid.
    """
    nb = _neighbours(dmap[None], px, py, mode)
    if nb is None:
        return torch.zeros((), dtype=dmap.dtype), False
    val = torch.zeros((), dtype=dmap.dtype)
    for w, r, c in nb:
        if not bool(valid[r, c]):
            return torch.zeros((), dtype=dmap.dtype), False
        val = val + w * dmap[r, c]
    return val, True


# ----------------------------------------------------------------------------------------------
# warps


def plane_sweep(src, planes, K_ref, K_src, src_T_ref, *, ref_size=None, mode="bilinear"):
    """Loop version of ``plane_sweep``: ``(B, C, D, H, W)`` and mask ``(B, D, H, W)``."""
    B, C, Hs, Ws = src.shape
    H, W = ref_size if ref_size is not None else (Hs, Ws)
    D = planes.shape[1]
    vals, masks = [], []
    for bi in range(B):
        A, b = _terms(K_ref[bi], K_src[bi], src_T_ref[bi])
        for i in range(D):
            for y in range(H):
                for x in range(W):
                    ok_d = _is_hypothesis(planes[bi, i])
                    hx, hy, hz = project_point(x, y, planes[bi, i], A, b) if ok_d else (0, 0, 0)
                    if _val(hz) > 0:
                        v, ok = sample_point(src[bi], hx / hz, hy / hz, mode)
                    else:
                        v, ok = torch.zeros(C, dtype=src.dtype), False
                    vals.append(v)
                    masks.append(ok)
    warped = torch.stack(vals).reshape(B, D, H, W, C).permute(0, 4, 1, 2, 3)
    return warped, torch.tensor(masks).reshape(B, D, H, W)


def warp_by_disparity(src, disparity_ref, K_ref, K_src, src_T_ref, *, mode="bilinear"):
    """Loop version of ``warp_by_disparity``: ``(B, C, H, W)`` and mask ``(B, 1, H, W)``."""
    B, C = src.shape[:2]
    H, W = disparity_ref.shape[-2:]
    vals, masks = [], []
    for bi in range(B):
        A, b = _terms(K_ref[bi], K_src[bi], src_T_ref[bi])
        for y in range(H):
            for x in range(W):
                d = disparity_ref[bi, 0, y, x]
                v, ok = torch.zeros(C, dtype=src.dtype), False
                if _is_estimate(d):
                    hx, hy, hz = project_point(x, y, d, A, b)
                    if _val(hz) > 0:
                        v, ok = sample_point(src[bi], hx / hz, hy / hz, mode)
                vals.append(v)
                masks.append(ok)
    warped = torch.stack(vals).reshape(B, H, W, C).permute(0, 3, 1, 2)
    return warped, torch.tensor(masks).reshape(B, 1, H, W)


def rescale_disparity(disparity_src, K_ref, K_src, src_T_ref):
    """Loop version of Eq. 3 with ``(x, y, 1, d_s)``: ``d_s / h'_z`` on the source grid, and mask."""
    B = disparity_src.shape[0]
    Hs, Ws = disparity_src.shape[-2:]
    vals, masks = [], []
    for bi in range(B):
        ref_T_src = torch.linalg.inv(src_T_ref[bi])
        A, b = _terms(K_src[bi], K_ref[bi], ref_T_src)  # source pixel -> reference camera
        for y in range(Hs):
            for x in range(Ws):
                ds = disparity_src[bi, 0, y, x]
                v, ok = torch.zeros((), dtype=disparity_src.dtype), False
                if _is_estimate(ds):
                    _, _, hz = project_point(x, y, ds, A, b)
                    if _val(hz) > 0:
                        v, ok = ds / hz, True
                vals.append(v)
                masks.append(ok)
    return (
        torch.stack(vals).reshape(B, 1, Hs, Ws),
        torch.tensor(masks).reshape(B, 1, Hs, Ws),
    )


def _sample_rescaled(dstar, mstar, px, py, hz, mode):
    if _val(hz) <= 0:
        return torch.zeros((), dtype=dstar.dtype), False
    return sample_map_point(dstar, mstar, px / hz, py / hz, mode)


def geometric_cost_volume(
    disparity_ref,
    disparity_src,
    planes,
    K_ref,
    K_src,
    src_T_ref,
    *,
    sample_at="estimate",
    mode="nearest",
):
    """Loop version of ``geometric_cost_volume``: ``(B, 2, D, H, W)`` and mask ``(B, 2, D, H, W)``.

    Channel 0 ``|d_ref(u) - d_i|`` (valid where ``d_ref(u)`` is an estimate); channel 1
    ``|d*_src(p) - d_i|`` with ``p = pi_src(u, d_ref(u))`` ("estimate", valid also needs ``d_ref(u)``)
    or ``p = pi_src(u, d_i)`` ("plane").
    """
    B = disparity_ref.shape[0]
    H, W = disparity_ref.shape[-2:]
    D = planes.shape[1]
    dstar, mstar = rescale_disparity(disparity_src, K_ref, K_src, src_T_ref)
    zero = torch.zeros((), dtype=disparity_ref.dtype)
    v0, m0, v1, m1 = [], [], [], []
    for bi in range(B):
        A, b = _terms(K_ref[bi], K_src[bi], src_T_ref[bi])
        for i in range(D):
            di = planes[bi, i]
            for y in range(H):
                for x in range(W):
                    dr = disparity_ref[bi, 0, y, x]
                    ok_r = _is_estimate(dr)
                    v0.append((dr - di).abs() if ok_r else zero)
                    m0.append(ok_r)
                    s, ok = zero, False
                    if sample_at == "estimate":
                        if ok_r:
                            hx, hy, hz = project_point(x, y, dr, A, b)
                            s, ok = _sample_rescaled(dstar[bi, 0], mstar[bi, 0], hx, hy, hz, mode)
                    elif sample_at == "plane":
                        if _is_hypothesis(di):
                            hx, hy, hz = project_point(x, y, di, A, b)
                            s, ok = _sample_rescaled(dstar[bi, 0], mstar[bi, 0], hx, hy, hz, mode)
                    else:
                        raise ValueError(sample_at)
                    v1.append((s - di).abs() if ok else zero)
                    m1.append(ok)
    vol = torch.stack([torch.stack(v0).reshape(B, D, H, W), torch.stack(v1).reshape(B, D, H, W)], 1)
    mask = torch.stack(
        [torch.tensor(m0).reshape(B, D, H, W), torch.tensor(m1).reshape(B, D, H, W)], 1
    )
    return vol, mask


def photometric_error(ref, src, disparity_ref, K_ref, K_src, src_T_ref, *, mode="bilinear"):
    """``|src(pi_src(u, d_ref(u))) - ref(u)|`` where the warp is valid, else 0."""
    warped, mask = warp_by_disparity(src, disparity_ref, K_ref, K_src, src_T_ref, mode=mode)
    return torch.where(mask, (warped - ref).abs(), torch.zeros_like(ref)), mask


def geometric_error(disparity_ref, disparity_src, K_ref, K_src, src_T_ref, *, mode="nearest"):
    """``|d*_src(pi_src(u, d_ref(u))) - d_ref(u)|`` where valid, else 0."""
    B = disparity_ref.shape[0]
    H, W = disparity_ref.shape[-2:]
    dstar, mstar = rescale_disparity(disparity_src, K_ref, K_src, src_T_ref)
    zero = torch.zeros((), dtype=disparity_ref.dtype)
    vals, masks = [], []
    for bi in range(B):
        A, b = _terms(K_ref[bi], K_src[bi], src_T_ref[bi])
        for y in range(H):
            for x in range(W):
                dr = disparity_ref[bi, 0, y, x]
                s, ok = zero, False
                if _is_estimate(dr):
                    hx, hy, hz = project_point(x, y, dr, A, b)
                    s, ok = _sample_rescaled(dstar[bi, 0], mstar[bi, 0], hx, hy, hz, mode)
                vals.append((s - dr).abs() if ok else zero)
                masks.append(ok)
    return torch.stack(vals).reshape(B, 1, H, W), torch.tensor(masks).reshape(B, 1, H, W)


def visual_hull(
    planes, disparities, K, cam_T_world, *, invalid="ignore", temperature=None, mode="nearest"
):
    """Loop version of Eq. 7: ``(B, 1, D, H, W)``.

    For view n, ``src_T_ref = T_n T_0^-1``, ``d*_n`` = view n's map rescaled into the reference
    frame, sampled at ``pi_n(u, d_i)``; view 0 reads ``d_0(u)`` itself (``pi_0(u, d) = u``).
    ``step(s) = 1 if s >= 0``; with a temperature ``sigmoid(s / temperature)``. A view that does
    not see the voxel is left out of the mean ("ignore"; no view at all gives 0) or counts 0
    ("carve").
    """
    B, V = disparities.shape[:2]
    H, W = disparities.shape[-2:]
    D = planes.shape[1]
    zero = torch.zeros((), dtype=disparities.dtype)
    out = []
    for bi in range(B):
        per_view = []
        for n in range(V):
            if n == 0:
                d0 = disparities[bi, 0, 0]
                per_view.append((None, d0, torch.isfinite(d0) & (d0 > 0)))
            else:
                src_T_ref = cam_T_world[bi, n] @ torch.linalg.inv(cam_T_world[bi, 0])
                dstar, mstar = rescale_disparity(
                    disparities[bi : bi + 1, n],
                    K[bi : bi + 1, 0],
                    K[bi : bi + 1, n],
                    src_T_ref[None],
                )
                per_view.append((_terms(K[bi, 0], K[bi, n], src_T_ref), dstar[0, 0], mstar[0, 0]))
        for i in range(D):
            di = planes[bi, i]
            for y in range(H):
                for x in range(W):
                    total, count = zero, 0
                    for n in range(V):
                        terms, dstar, mstar = per_view[n]
                        if not _is_hypothesis(di):
                            s, ok = zero, False
                        elif terms is None:
                            s, ok = (dstar[y, x], True) if bool(mstar[y, x]) else (zero, False)
                        else:
                            hx, hy, hz = project_point(x, y, di, *terms)
                            s, ok = _sample_rescaled(dstar, mstar, hx, hy, hz, mode)
                        if ok:
                            if temperature is None:
                                total = total + (1.0 if _val(s - di) >= 0 else 0.0)
                            else:
                                total = total + torch.sigmoid((s - di) / temperature)
                            count += 1
                        elif invalid == "carve":
                            count += 1
                        elif invalid != "ignore":
                            raise ValueError(invalid)
                    out.append(total / count if count else zero)
    return torch.stack(out).reshape(B, 1, D, H, W)


# ----------------------------------------------------------------------------------------------
# cost volumes and regression


def concat_volume(ref, warped):
    """``out[:, :C, i] = ref``, ``out[:, C:, i] = warped[:, :, i]``."""
    D = warped.shape[2]
    return torch.stack([torch.cat([ref, warped[:, :, i]], 1) for i in range(D)], 2)


def variance_volume(ref, warped_views):
    """Population variance over ``[ref broadcast over D] + warped_views`` (MVSNet)."""
    views = [ref[:, :, None].expand_as(warped_views[0])] + list(warped_views)
    n = len(views)
    mean = sum(views) / n
    return sum((v - mean) ** 2 for v in views) / n


def groupwise_correlation(ref, warped, groups: int):
    """``out[:, g] = mean over the g-th group of C/G channels of ref * warped`` (GwcNet)."""
    C = ref.shape[1]
    per = C // groups
    outs = []
    for g in range(groups):
        acc = 0
        for c in range(g * per, (g + 1) * per):
            acc = acc + ref[:, c, None] * warped[:, c]
        outs.append(acc / per)
    return torch.stack(outs, 1)


def _planes_at(planes, bi, y, x):
    return planes[bi] if planes.dim() == 2 else planes[bi, :, y, x]


def expected_disparity(logits, planes, *, return_probability=False):
    """Per pixel ``p = softmax(logits)`` over D, ``sum_i p_i d_i``."""
    if logits.dim() == 5:
        logits = logits[:, 0]
    B, D, H, W = logits.shape
    disp, prob = [], []
    for bi in range(B):
        for y in range(H):
            for x in range(W):
                lv = logits[bi, :, y, x]
                e = torch.exp(lv - lv.max())
                p = e / e.sum()
                disp.append((p * _planes_at(planes, bi, y, x)).sum())
                prob.append(p)
    d = torch.stack(disp).reshape(B, 1, H, W)
    if return_probability:
        return d, torch.stack(prob).reshape(B, H, W, D).permute(0, 3, 1, 2)
    return d


def confidence(probability, planes, disparity):
    """MVSNet: with ``idx`` the (fractional) plane index of the estimate and ``f = floor(idx)``,
    the summed probability of planes ``f - 1 .. f + 2`` that exist. ``idx`` is the linear
    interpolation of the estimate between consecutive planes (``(d - d_0) / interval`` for uniform
    planes), clamped to ``[0, D - 1]``."""
    B, D, H, W = probability.shape
    out = []
    for bi in range(B):
        for y in range(H):
            for x in range(W):
                pl = [_val(v) for v in _planes_at(planes, bi, y, x)]
                d = _val(disparity[bi, 0, y, x])
                idx = 0.0
                for k in range(D - 1):
                    lo, hi = pl[k], pl[k + 1]
                    if d >= hi:
                        idx = k + 1.0
                    elif d >= lo:
                        idx = k + (d - lo) / (hi - lo)
                idx = min(max(idx, 0.0), D - 1.0)
                f = math.floor(idx)
                acc = torch.zeros((), dtype=probability.dtype)
                for j in range(f - 1, f + 3):
                    if 0 <= j < D:
                        acc = acc + probability[bi, j, y, x]
                out.append(acc)
    return torch.stack(out).reshape(B, 1, H, W)


# ----------------------------------------------------------------------------------------------
# metrics


def depth_metrics(pred_depth, gt_depth, mask=None):
    """The release's per-image metrics (docs/api.md, depth_metrics), in float64 Python arithmetic.

    Valid: ``1e-8 < gt < 1e10`` and ``1e-8 < pred < 1e10`` (non-finite = invalid) and ``mask``.
    ``delta = (max(gt) - min(gt)) / 100`` over the image's valid ground truth (``1e-8 < gt < 1e10``
    and ``mask``, whatever the prediction there): the release's "over the valid GT".
    """
    keys = [
        "L1", "L1_inv", "L1_rel", "sc_inv", "inlier_1", "inlier_3", "inlier_5", "inlier_10",
        "rmse", "rmse_inv", "log_mae", "log_rmse", "sq_rel", "valid_pixels",
    ]  # fmt: skip
    res = {k: [] for k in keys}
    B = gt_depth.shape[0]
    for bi in range(B):
        g_all = gt_depth[bi].reshape(-1).tolist()
        p_all = pred_depth[bi].reshape(-1).tolist()
        m_all = (
            [True] * len(g_all)
            if mask is None
            else [bool(v) for v in mask[bi].reshape(-1).tolist()]
        )
        pairs, gt_valid = [], []
        for g, p, m in zip(g_all, p_all, m_all):
            p = 0.0 if math.isnan(p) else p
            if m and math.isfinite(g) and 1e-8 < g < 1e10:
                gt_valid.append(g)
                if math.isfinite(p) and 1e-8 < p < 1e10:
                    pairs.append((g, p))
        n = len(pairs)
        res["valid_pixels"].append(float(n))
        if n == 0:
            for k in keys[:-1]:
                res[k].append(0.0)
            continue

        def mean(f):
            return sum(f(g, p) for g, p in pairs) / n

        res["L1"].append(mean(lambda g, p: abs(g - p)))
        res["L1_inv"].append(mean(lambda g, p: abs(1 / g - 1 / p)))
        res["L1_rel"].append(mean(lambda g, p: abs(g - p) / g))
        e1 = mean(lambda g, p: math.log(g) - math.log(p))
        e2 = mean(lambda g, p: (math.log(g) - math.log(p)) ** 2)
        res["sc_inv"].append(math.sqrt(max(e2 - e1 * e1, 0.0)))
        delta = (max(gt_valid) - min(gt_valid)) / 100.0
        for k in (1, 3, 5, 10):
            # an exact prediction is an inlier; delta == 0 (constant GT): only exact ones are
            share = mean(lambda g, p: float(g == p or (delta > 0 and abs(g - p) / delta < k)))
            res[f"inlier_{k}"].append(100.0 * share)
        res["rmse"].append(math.sqrt(mean(lambda g, p: (g - p) ** 2)))
        res["rmse_inv"].append(math.sqrt(mean(lambda g, p: (1 / g - 1 / p) ** 2)))
        res["log_mae"].append(mean(lambda g, p: abs(math.log(g) - math.log(p))))
        res["log_rmse"].append(math.sqrt(mean(lambda g, p: (math.log(g) - math.log(p)) ** 2)))
        res["sq_rel"].append(mean(lambda g, p: (g - p) ** 2 / g**2))
    return {k: torch.tensor(v, dtype=torch.float64) for k, v in res.items()}


# ----------------------------------------------------------------------------------------------
# parametrisations for gradient comparisons (a 4x4 / 3x3 tensor has off-manifold directions in
# which two correct implementations may differ; these maps stay on the manifold)


def pose_from_params(omega: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``(B, 3)`` axis-angle and ``(B, 3)`` translation -> rigid ``(B, 4, 4)`` (Rodrigues)."""
    B = omega.shape[0]
    theta = torch.sqrt((omega**2).sum(-1) + 1e-300)[:, None, None]
    k = omega / theta[:, :, 0]
    zero = torch.zeros_like(k[:, 0])
    Kx = torch.stack(
        [torch.stack([zero, -k[:, 2], k[:, 1]], -1),
         torch.stack([k[:, 2], zero, -k[:, 0]], -1),
         torch.stack([-k[:, 1], k[:, 0], zero], -1)], 1,
    )  # fmt: skip
    eye = torch.eye(3, dtype=omega.dtype).expand(B, 3, 3)
    R = eye + torch.sin(theta) * Kx + (1 - torch.cos(theta)) * Kx @ Kx
    top = torch.cat([R, t[:, :, None]], 2)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=omega.dtype).expand(B, 1, 4)
    return torch.cat([top, bottom], 1)


def pose_to_params(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse of :func:`pose_from_params` for rotations by less than pi."""
    R = T[:, :3, :3]
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    theta = torch.acos(cos)
    w = torch.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    s = torch.sin(theta)
    scale = torch.where(s.abs() > 1e-12, theta / (2 * torch.where(s.abs() > 1e-12, s, 1.0)), 0.5)
    return w * scale[:, None], T[:, :3, 3].clone()


def K_from_params(p: torch.Tensor) -> torch.Tensor:
    """``(B, 4)`` ``(fx, fy, cx, cy)`` -> ``(B, 3, 3)`` (no skew, last row exactly (0, 0, 1))."""
    zero = torch.zeros_like(p[:, 0])
    one = torch.ones_like(p[:, 0])
    return torch.stack(
        [torch.stack([p[:, 0], zero, p[:, 2]], -1),
         torch.stack([zero, p[:, 1], p[:, 3]], -1),
         torch.stack([zero, zero, one], -1)], 1,
    )  # fmt: skip


def K_to_params(K: torch.Tensor) -> torch.Tensor:
    return torch.stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]], -1).clone()
