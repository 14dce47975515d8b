"""Plane-sweep matching costs and semi-global cost aggregation for :mod:`mvsgeom.core.classical` (private).

Layouts: a cost volume here is ``(D, H, W)`` (one reference image, no batch), costs lower
is better. Window sums use integral images (two cumulative sums), which costs the same for
any window size and is exact up to float rounding.
"""

from __future__ import annotations

import torch

from ._sampling import sample
from .disparity import valid_planes
from .projection import project_planes, ray_terms


def _window_diff(c: torch.Tensor, radius: int, dim: int) -> torch.Tensor:
    """From inclusive prefix sums ``c`` along ``dim``, the sums over ``[i - r, i + r]`` clipped to the axis."""
    n = c.shape[dim]
    k = 2 * radius + 1
    if n < k:  # windows wider than the axis: gather plainly
        idx = torch.arange(n, device=c.device)
        hi = c.index_select(dim, (idx + radius).clamp_max(n - 1))
        lo_idx = idx - radius - 1
        lo = c.index_select(dim, lo_idx.clamp_min(0))
        mask = (
            (lo_idx >= 0)
            .to(c.dtype)
            .reshape([-1 if d == dim % c.ndim else 1 for d in range(c.ndim)])
        )
        return hi - lo * mask
    out = torch.empty_like(c)
    nar = lambda t, start, length: t.narrow(dim, start, length)  # noqa: E731
    nar(out, 0, radius + 1).copy_(nar(c, radius, radius + 1))  # windows clipped on the left
    torch.sub(nar(c, k, n - k), nar(c, 0, n - k), out=nar(out, radius + 1, n - k))  # interior
    tail = nar(c, n - 1, 1)  # windows clipped on the right
    torch.sub(tail, nar(c, n - k, radius), out=nar(out, n - radius, radius))
    return out


def box_sum(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Sum over the ``(2r+1) x (2r+1)`` window of each pixel of ``(..., H, W)``, zeros outside."""
    if radius == 0:
        return x
    c = _window_diff(x.cumsum(-1), radius, -1)
    return _window_diff(c.cumsum_(-2), radius, -2)


class GreySweep:
    """:func:`mvsgeom.plane_sweep` of one source image, with ``A u`` and ``b`` computed once.

    The geometry and the sampling are the core's (:func:`mvsgeom.core.projection.ray_terms`,
    :func:`mvsgeom.core.projection.project_planes`, :func:`mvsgeom.core._sampling.sample`), so masks
    and values equal :func:`mvsgeom.plane_sweep`'s; the tests pin it to it.
    """

    def __init__(
        self,
        src: torch.Tensor,
        K_ref: torch.Tensor,
        K_src: torch.Tensor,
        src_T_ref: torch.Tensor,
        size: tuple[int, int],
        dtype: torch.dtype | None = None,
    ):
        # src (C, Hs, Ws); K_ref, K_src (1, 3, 3); src_T_ref (1, 4, 4). With a ``dtype``, the
        # ray terms are computed in the cameras' dtype and then cast (projection and sampling
        # in ``dtype``).
        self.size = size
        Au, b = ray_terms(K_ref, K_src, src_T_ref, *size)  # (1, 3, P), (1, 3)
        dtype = dtype or src.dtype
        self.Au, self.b = Au.to(dtype), b.to(dtype)
        self.src = src[None].to(dtype)  # (1, C, Hs, Ws)

    def __call__(self, planes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``planes (d,)`` -> ``warped (C, d, H, W)`` and ``valid (d, H, W)``, as plane_sweep: 0 where invalid."""
        H, W = self.size
        d = planes.shape[0]
        planes = planes.to(self.Au.dtype)[None]
        usable = valid_planes(planes)
        xy, front = project_planes(self.Au, self.b, planes, usable)
        out, valid = sample(
            self.src,
            xy.view(1, d * H, W, 2),
            front.view(1, d * H, W),
            mode="bilinear",
            overwrite=True,
        )
        return out.view(-1, d, H, W), valid.view(d, H, W)


class ZNCC:
    """``1 - ZNCC`` over square windows between a reference image and warped source planes.

    ``ZNCC = cov / sqrt((var_r + s^2)(var_w + s^2))`` with a small floor ``s`` (in units of
    the image's standard deviation) that sends textureless windows to cost 1 instead of
    amplifying noise. Windows are clipped at the image border. Costs lie in ``[0, 2]``.
    """

    def __init__(self, ref: torch.Tensor, radius: int, floor: float = 0.02):
        # ref: (H, W), already standardised
        self.radius = radius
        n = box_sum(torch.ones_like(ref), radius)  # (H, W) in-image pixels per window
        self.ref = ref
        self.inv_n = 1 / n
        self.mu_r = box_sum(ref, radius) / n
        var_r = (box_sum(ref * ref, radius) / n - self.mu_r**2).clamp_min(0)
        self.n_s2 = n * floor**2
        self.r_scale = torch.rsqrt(n * (var_r + floor**2))  # 1 / sqrt(n (var_r + s^2))

    def __call__(self, warped: torch.Tensor) -> torch.Tensor:
        """``warped (d, H, W)`` -> cost ``(d, H, W)``."""
        d = warped.shape[0]
        buf = warped.new_empty(3 * d, *warped.shape[1:])
        buf[:d] = warped
        torch.mul(warped, warped, out=buf[d : 2 * d])
        torch.mul(warped, self.ref, out=buf[2 * d :])
        sums = box_sum(buf, self.radius)
        s_w, s_ww, s_wr = sums[:d], sums[d : 2 * d], sums[2 * d :]
        cov = s_wr.addcmul_(s_w, self.mu_r, value=-1)  # n cov
        var = (
            s_ww.sub_(s_w.square_().mul_(self.inv_n)).clamp_min_(0).add_(self.n_s2)
        )  # n (var_w + s^2)
        zncc = cov.mul_(var.rsqrt_()).mul_(self.r_scale)
        return zncc.neg_().add_(1).clamp_(0, 2)


def insert_best_k(best: torch.Tensor, cost: torch.Tensor) -> None:
    """Insert ``cost (D, H, W)`` into the ascending buffers ``best (k, D, H, W)`` in place."""
    c = cost
    for j in range(best.shape[0]):
        hi = torch.maximum(best[j], c) if j + 1 < best.shape[0] else None
        torch.minimum(best[j], c, out=best[j])
        c = hi


def _scan(
    cost: torch.Tensor,
    out: torch.Tensor,
    guide: torch.Tensor | None,
    diagonal: bool,
    p1: float,
    p2: float,
    gamma: float | None,
) -> None:
    """SGM along the first axis, both ways: straight paths, plus the diagonals if asked.

    ``cost (L, D, A)`` (step-major; any strides, best with each step's ``(D, A)`` rows
    contiguous): the scan runs over ``L``; the ``2`` or ``6`` path costs are added into
    ``out (L, D, A)`` in place. On a diagonal path the predecessor of row ``a`` is row
    ``a -+ 1`` of the previous step; a path that enters from outside the image starts afresh
    (its predecessor costs are 0). With a ``guide (L, A)`` image and ``gamma``, the jump
    penalty between two pixels is ``max(p1, p2 / (1 + |g_p - g_q| / gamma))`` (edge-aware).

    Implementation: the two directions run together (index 0 forward from step 0, index 1
    backward from step ``L - 1``), reading the cost and writing ``out`` at their own step, so
    nothing is flipped or stacked. The previous step's costs live in a buffer padded by one
    zero row on each side; one ``as_strided`` view reads, for path ``j`` with row shift
    ``1 - j``, the shifted rows without copying, so each step is ~9 passes over ``(2, n, D, A)``.
    """
    L, D, A = cost.shape
    n = 3 if diagonal else 1
    buf = cost.new_zeros(2, n, D, A + 2)  # previous step, rows padded by zeros
    S0, S1, S2, _ = buf.stride()
    if diagonal:  # path j reads rows a - 1 + j: j = 0 is dy = +1, j = 1 straight, j = 2 dy = -1
        prev = buf.as_strided((2, n, D, A), (S0, S1 + 1, S2, 1), buf.storage_offset())
    else:
        prev = buf[..., 1 : A + 1]
    interior = buf[..., 1 : A + 1]
    interior[0].copy_(cost[0].expand(n, D, A))
    interior[1].copy_(cost[L - 1].expand(n, D, A))

    def accumulate(i: int) -> None:
        if n == 1:
            out[i] += interior[0, 0]
            out[L - 1 - i] += interior[1, 0]
        else:
            total = interior.sum(1)  # (2, D, A)
            out[i] += total[0]
            out[L - 1 - i] += total[1]

    accumulate(0)
    if gamma is not None:
        gbuf = guide.new_zeros(2, n, A + 2)
        gprev = (
            gbuf.as_strided((2, n, A), (gbuf.stride(0), gbuf.stride(1) + 1, 1))
            if diagonal
            else gbuf[..., 1 : A + 1]
        )
        gvalid = torch.zeros_like(gbuf, dtype=torch.bool)
        gvalid[..., 1 : A + 1] = True
        gok = gvalid.as_strided(gprev.shape, gprev.stride()) if diagonal else gvalid[..., 1 : A + 1]
        gcur = guide.new_empty(2, 1, A)
        gbuf[0, :, 1 : A + 1] = guide[0]
        gbuf[1, :, 1 : A + 1] = guide[L - 1]
    for i in range(1, L):
        m = prev.amin(2, keepdim=True)  # (2, n, 1, A)
        if gamma is not None:
            gcur[0, 0] = guide[i]
            gcur[1, 0] = guide[L - 1 - i]
            jump = torch.where(gok, (gcur - gprev).abs(), torch.zeros_like(gprev))
            pen = (p2 / (1 + jump / gamma)).clamp_min(p1)[:, :, None]  # (2, n, 1, A)
            gbuf[..., 1 : A + 1] = gcur
            best = torch.minimum(prev, m + pen)
        else:
            best = torch.minimum(prev, m + p2)
        step = prev + p1
        torch.minimum(best[:, :, 1:], step[:, :, :-1], out=best[:, :, 1:])
        torch.minimum(best[:, :, :-1], step[:, :, 1:], out=best[:, :, :-1])
        best -= m
        torch.add(best[0], cost[i], out=interior[0])
        torch.add(best[1], cost[L - 1 - i], out=interior[1])
        accumulate(i)


def sgm(
    cost: torch.Tensor,
    p1: float,
    p2: float,
    *,
    paths: int = 8,
    guide: torch.Tensor | None = None,
    gamma: float | None = None,
) -> torch.Tensor:
    """Semi-global aggregation (Hirschmueller 2008) of a ``(D, H, W)`` volume over 4 or 8 paths.

    Labels are the plane indices: a step of one plane between neighbouring pixels costs
    ``p1``, a larger jump ``p2`` (reduced across edges of ``guide (H, W)`` when ``gamma``
    is given). Returns the summed path costs ``(D, H, W)``.
    """
    # paths along H: each step reads a (D, W) slice of the volume as it is
    total = torch.zeros_like(cost)
    _scan(cost.permute(1, 0, 2), total.permute(1, 0, 2), guide, False, p1, p2, gamma)
    # paths along W (and the diagonals): step-major copy (W, D, H), one transposition each way
    across = cost.new_zeros(cost.shape[2], cost.shape[0], cost.shape[1])
    g_t = None if guide is None else guide.T.contiguous()
    _scan(cost.permute(2, 0, 1).contiguous(), across, g_t, paths == 8, p1, p2, gamma)
    return total.add_(across.permute(1, 2, 0))


def box_mean(cost: torch.Tensor, radius: int) -> torch.Tensor:
    """Mean over ``(2r+1)^2`` windows of every plane of ``(D, H, W)`` (in-image pixels only)."""
    count = box_sum(torch.ones_like(cost[:1]), radius)
    return box_sum(cost, radius) / count
