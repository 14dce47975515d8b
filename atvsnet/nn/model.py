"""ATVSNet: the aggregated two-view stereo network, for any number of views V >= 2 (the data flow:
``docs/model.md``). Only the aggregations and the hull mix pairs: the order of the sources does not matter.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

import mvsgeom
from mvsgeom import check_choice, disparity_to_depth
from mvsgeom.core.checks import check_floating
from atvsnet.nn.aggregation import AttentionalAggregation
from atvsnet.nn.config import MULTIPLE, STRIDE, ATVSNetConfig
from atvsnet.nn.features import FeatureExtractor
from atvsnet.nn.refinement import Refinement, geometric_inputs, photometric_inputs
from atvsnet.nn.regularization import CostRegularization


@dataclass
class ATVSNetOutput:
    """What ``ATVSNet.forward`` returns; maps ``(B, 1, H, W)`` at full resolution.

    Attributes:
        disparity: the final estimate (the refined ``d^R`` when ``config.refine``).
        depth: ``1 / disparity``, 0 where the disparity is not positive.
        confidence: probability mass of the 4 planes around the estimate.
        initial_disparity: the initial reference estimate ``d~_ref`` (the AAM1 volume's;
            without AAM1 the mean of the pairs' own estimates).
        stack_disparities: the CRM stacks' estimates ``d^1, d^2, d^3``, each ``(B, N, 1, H, W)``
            (one per pair), or ``()`` when run without intermediates.
        logits: ``(B, D, H/4, W/4)`` the final output head's logits.
    """

    disparity: torch.Tensor
    depth: torch.Tensor
    confidence: torch.Tensor
    initial_disparity: torch.Tensor
    stack_disparities: tuple[torch.Tensor, ...]
    logits: torch.Tensor


class _Pair:
    """Cameras of pair (reference, view n) on the 1/4-resolution grid."""

    def __init__(self, n: int, K4: torch.Tensor, cam_T_world: torch.Tensor):
        self.n = n
        self.K_ref, self.K_src = K4[:, 0], K4[:, n]  # (B, 3, 3)
        self.src_T_ref = mvsgeom.relative_pose(cam_T_world[:, 0], cam_T_world[:, n])  # (B, 4, 4)
        self.ref_T_src = mvsgeom.relative_pose(cam_T_world[:, n], cam_T_world[:, 0])
        self.cams = (self.K_ref, self.K_src, self.src_T_ref)  # the two-view ops' camera arguments


class ATVSNet(nn.Module):
    """A-TVSNet (paper Sec. 3-5): one network for two and for many views (the inputs' rules: ``docs/model.md``).

    ``forward(images (B, V, 3, H, W), K (B, V, 3, 3), cam_T_world (B, V, 4, 4), planes (B, D), *,
    intermediates=None)`` -> :class:`ATVSNetOutput`; ``intermediates`` (default ``self.training``)
    adds the stacks' disparities. Unusable inputs raise ``ShapeError`` / ``ValueError`` naming the
    argument, checked once here (the inner mvsgeom ops run under ``mvsgeom.checks.disabled()``).
    Inputs of another floating dtype than the parameters are cast to it (all alike). A pixel with a
    NaN/inf channel is masked: set to 0 (the standardised mean) before the features; a reference
    pixel that was non-finite gets no estimate (disparity, depth and confidence 0).

    Example:
        >>> model = ATVSNet(ATVSNetConfig.tiny())
        >>> K = torch.tensor([[60.0, 0, 47.5], [0, 60.0, 31.5], [0, 0, 1]]).expand(1, 3, 3, 3)
        >>> cam_T_world = torch.eye(4).repeat(1, 3, 1, 1)
        >>> cam_T_world[:, 1:, 0, 3] = torch.tensor([-0.1, 0.1])
        >>> out = model(torch.rand(1, 3, 3, 64, 96), K, cam_T_world, mvsgeom.disparity_planes(0.1, 0.02, 32))
        >>> out.disparity.shape, len(out.stack_disparities), out.stack_disparities[0].shape
        (torch.Size([1, 1, 64, 96]), 3, torch.Size([1, 2, 1, 64, 96]))
    """

    def __init__(self, config: ATVSNetConfig | None = None):
        super().__init__()
        self.config = config = ATVSNetConfig.paper() if config is None else config
        c, points = config.crm_channels, config.aggregation_points
        self.features = FeatureExtractor(config)
        self.regularization = CostRegularization(config)
        self.aam1 = AttentionalAggregation(c, kind=config.aggregation) if "aam1" in points else None
        self.refinement = Refinement(config) if config.refine else None
        # the last aggregation always exists: N volumes must become one (mean if not learned)
        self.aam2 = AttentionalAggregation(
            c, kind=config.aggregation if "aam2" in points else "mean"
        )
        self.set_volume_format(torch.channels_last_3d)

    def set_volume_format(self, memory_format=torch.channels_last_3d) -> ATVSNet:
        """Memory format (``torch.channels_last_3d`` or ``contiguous_format``) of the 3-D networks'
        weights and of the cost volumes fed to them; the layers keep it. Values agree to rounding."""
        formats = (torch.channels_last_3d, torch.contiguous_format)
        check_choice("memory_format", memory_format, formats)
        for m in self.modules():
            if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d)):
                m.weight.data = m.weight.data.contiguous(memory_format=memory_format)
        self.volume_format = memory_format
        return self

    def forward(
        self, images: Tensor, K: Tensor, cam_T_world: Tensor, planes: Tensor, *, intermediates=None
    ) -> ATVSNetOutput:
        _check_inputs(images, K, cam_T_world, planes, self.config.norm)  # once, at the boundary
        with mvsgeom.checks.disabled():  # the inner mvsgeom calls get what was checked here
            return self._forward(images, K, cam_T_world, planes, intermediates=intermediates)

    def _forward(self, images, K, cam_T_world, planes, *, intermediates=None) -> ATVSNetOutput:
        cfg = self.config
        B, V, _, H, W = images.shape
        param = next(self.parameters(), None)
        images, K, cam_T_world, planes = _to_dtype(param, images, K, cam_T_world, planes)
        images, seen = _mask_non_finite(images)  # (B, V, 3, H, W), (B, V, H, W): NaN/inf -> 0
        intermediates = self.training if intermediates is None else intermediates
        size = (H, W)

        # 1. per-view features at 1/4 resolution, and the cameras of that grid
        high, low = zip(*(self.features(images[:, v]) for v in range(V)))  # V x (B, F, h, w)
        K4 = mvsgeom.scale_intrinsics(K.flatten(0, 1), 1 / STRIDE).unflatten(0, (B, V))
        pairs = [_Pair(n, K4, cam_T_world) for n in range(1, V)]

        # 2. per pair: CRM reference -> source, and source -> reference for d~_src
        filtered, stack_logits, disparity_src = [], [], []
        for p in pairs:
            # (B, b, D, h, w), 3 x (B, D, h, w) or ()
            volume, logits = self._regularize(
                high[0], high[p.n], planes, *p.cams, all_logits=intermediates
            )
            filtered.append(volume)
            stack_logits.append(logits)
            if cfg.needs_source_disparity:
                back = (p.K_src, p.K_ref, p.ref_T_src)
                volume, _ = self._regularize(high[p.n], high[0], planes, *back)
                logits_src = self.regularization.logits(volume)
                disparity_src.append(mvsgeom.expected_disparity(logits_src, planes))
            del volume

        # 3. AAM1: one volume shared by all pairs; without it each pair keeps its own
        shared = self.aam1 is not None
        volumes = [self.aam1(filtered)] if shared else filtered  # (B, b, D, h, w) each
        del filtered
        base_logits = [self.regularization.logits(v) for v in volumes]  # (B, D, h, w) each
        initial = torch.stack([self._regress(x, planes, size)[0] for x in base_logits]).mean(0)

        # 4.-5. refinement per pair, AAM2, output head
        if self.refinement is None:
            final_logits = self.regularization.logits(self.aam2(volumes))  # (B, D, h, w)
        else:
            disparity_ref = [mvsgeom.expected_disparity(x, planes) for x in base_logits]
            hulls = [self._hull(d, disparity_src, planes, K4, cam_T_world) for d in disparity_ref]
            refined = []
            for i, p in enumerate(pairs):
                j, d_src = (0 if shared else i), (disparity_src[i] if disparity_src else None)
                args = (volumes[j], base_logits[j], disparity_ref[j], d_src, hulls[j], low, planes)
                refined.append(self._refine(p, *args))
            del volumes
            final_logits = self.refinement.logits(self.aam2(refined))  # (B, D, h, w)

        disparity, probability = self._regress(final_logits, planes, size)  # (B, 1|D, H, W)
        confidence = mvsgeom.confidence(probability, planes, disparity)
        del probability
        stacks = ()
        if intermediates:
            stacks = tuple(  # 3 x (B, N, 1, H, W)
                torch.stack([self._regress(x[k], planes, size)[0] for x in stack_logits], dim=1)
                for k in range(len(stack_logits[0]))
            )
        ref = seen[:, :1]  # (B, 1, H, W): a reference pixel that was NaN/inf gets no estimate
        disparity, confidence, initial = (
            torch.where(ref, x, torch.zeros_like(x)) for x in (disparity, confidence, initial)
        )
        stacks = tuple(torch.where(ref[:, None], x, torch.zeros_like(x)) for x in stacks)
        depth = disparity_to_depth(disparity)[0]
        return ATVSNetOutput(disparity, depth, confidence, initial, stacks, final_logits)

    def _regularize(self, ref, src, planes, K_ref, K_src, src_T_ref, *, all_logits=False):
        """Concatenation volume of one ordered pair -> CRM; the 2F-channel volume dies here."""
        size, chunk = tuple(ref.shape[-2:]), self.config.sweep_chunk
        cams = (K_ref, K_src, src_T_ref)
        warped, _ = mvsgeom.plane_sweep(src, planes, *cams, ref_size=size, chunk=chunk)
        # (B, F, D, h, w); invalid samples are 0 -> (B, 2F, D, h, w)
        cost = mvsgeom.concat_volume(ref, warped).contiguous(memory_format=self.volume_format)
        del warped
        return self.regularization(cost, all_logits=all_logits)

    def _hull(self, disparity_ref, disparity_src, planes, K4, cam_T_world) -> torch.Tensor | None:
        """The visual hull over all V views (paper Eq. 7), ``(B, 1, D, h, w)``, if used."""
        if not self.config.uses_hull:
            return None
        views = torch.stack([disparity_ref, *disparity_src], dim=1)  # (B, V, 1, h, w)
        invalid, temperature = self.config.hull_invalid, self.config.hull_temperature
        return mvsgeom.visual_hull(
            planes, views, K4, cam_T_world, invalid=invalid, temperature=temperature
        )

    def _refine(
        self, pair, volume, logits, disparity_ref, disparity_src, hull, low, planes
    ) -> torch.Tensor:
        """Refinement of one pair: build its inputs (mvsgeom), return ``C^R (B, b, D, h, w)``."""
        cfg, inputs = self.config, self.config.refine_inputs
        photometric = geometric = None
        if cfg.uses_photometric:  # (B, Cp, D, h, w)
            photometric = photometric_inputs(
                low[0],
                low[pair.n],
                planes,
                disparity_ref,
                *pair.cams,
                volume="V_p" in inputs,
                error="e_p" in inputs,
                chunk=cfg.sweep_chunk,
            )
        if cfg.uses_geometric:  # (B, Cg, D, h, w)
            geometric = geometric_inputs(
                disparity_ref,
                disparity_src,
                planes,
                *pair.cams,
                volume="V_g" in inputs,
                error="e_g" in inputs,
                sample_at=cfg.sample_at,
            )
        return self.refinement(
            volume, logits, photometric=photometric, geometric=geometric, hull=hull
        )

    @staticmethod
    def _regress(logits: torch.Tensor, planes: torch.Tensor, size: tuple[int, int]):
        """Logits ``(B, D, h, w)`` -> upsampled to ``size`` (float32) -> softmax over D -> expectation:
        the disparity ``(B, 1, H, W)`` and the probability ``(B, D, H, W)``."""
        logits = F.interpolate(logits.float(), size=size, mode="bilinear", align_corners=False)
        return mvsgeom.expected_disparity(logits, planes, return_probability=True)


def _to_dtype(param, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Images and cameras in the parameters' dtype (float64 inputs into a float32 model: cast)."""
    if param is None:
        return tensors
    return tuple(x if x.dtype == param.dtype else x.to(param.dtype) for x in tensors)


def _mask_non_finite(images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels with a NaN/inf channel set to 0 (the standardised mean), and ``(B, V, H, W)`` bool,
    the pixels that were finite; no host synchronisation."""
    finite = torch.isfinite(images).all(2)  # (B, V, H, W)
    return images.masked_fill(~finite[:, :, None], 0), finite


def _check_inputs(images, K, cam_T_world, planes, norm: str) -> tuple[int, int, int, int]:
    """Refuse every input the network cannot use, naming the argument (see ``ATVSNet``)."""
    dims = mvsgeom.check_shapes({"images": (images, "B V 3 H W")})
    B, V, H, W = (dims[k] for k in "BVHW")
    M = MULTIPLE
    small = norm in ("batch", "instance") and H * W < 2 * M * M
    size = f"H and W must be positive and divisible by {M} (at least {M}), got {H}x{W}"
    tiny = f"{H}x{W} is below the minimum size {M}x{2 * M} (or {2 * M}x{M}) for norm={norm!r}: "
    tiny += f"the deepest 3-D level would hold one cell per channel, which {norm} normalisation "
    tiny += f"cannot normalise (norm='group' allows {M}x{M})"
    dtype = "expected floating-point images (standardised per image, see mvsgeom.synthetic."
    dtype += (
        f"standardize_images), got dtype {images.dtype}; convert first, e.g. images.float() / 255"
    )
    for bad, message in (
        (B < 1, f"batch size B must be >= 1, got {tuple(images.shape)}"),
        (V < 2, f"need V >= 2 views (a reference and a source), got V = {V}"),
        (H < M or W < M or H % M or W % M, size),
        (small, tiny),
        (not images.is_floating_point(), dtype),
    ):
        if bad:
            raise mvsgeom.ShapeError(f"images: {message}")
    mvsgeom.check_shapes(
        {"K": (K, "B V 3 3"), "cam_T_world": (cam_T_world, "B V 4 4"), "planes": (planes, "B D")},
        dims=dims,
    )
    if dims["D"] < 1 or dims["D"] % 8:
        raise mvsgeom.ShapeError(
            f"planes: expected (B, D) with D a positive multiple of 8, got {tuple(planes.shape)}"
        )
    check_floating(K=K, cam_T_world=cam_T_world, planes=planes)
    mvsgeom.check_planes(planes=planes)  # finite and >= 0 (mvsgeom.valid_planes)
    mvsgeom.check_intrinsics(K=K)
    mvsgeom.check_rigid(cam_T_world=cam_T_world)
    return B, V, H, W
