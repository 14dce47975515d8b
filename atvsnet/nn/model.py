"""ATVSNet: the aggregated two-view stereo network, for any number of views V >= 2 (the data flow:
``docs/model.md``). Only the aggregations and the hull mix pairs: the order of the sources does not matter.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

import mvsgeom
import mvsgeom.core.checks
from mvsgeom import check_choice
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


class ATVSNet(nn.Module):
    """A-TVSNet (paper Sec. 3-5): one network for two and for many views (the inputs' rules: ``docs/model.md``).

    ``forward(images (B, V, 3, H, W), K (B, V, 3, 3), cam_T_world (B, V, 4, 4), planes (B, D), *,
    intermediates=None)`` -> :class:`ATVSNetOutput`; ``intermediates`` (default ``self.training``)
    adds the stacks' disparities. Unusable inputs raise ``ShapeError`` / ``ValueError`` naming the argument.
    Inputs of another floating dtype than the parameters are cast to it (all of them alike). An image
    pixel with a NaN/inf channel is masked: set to 0 (the standardised mean) before the features, and a
    reference pixel that was non-finite gets no estimate (disparity, depth and confidence 0).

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

    def set_volume_format(
        self, memory_format: torch.memory_format = torch.channels_last_3d
    ) -> ATVSNet:
        """Memory format (``torch.channels_last_3d`` or ``contiguous_format``) of the 3-D networks'
        weights and of the cost volumes fed to them; the layers keep it. Values agree to rounding."""
        check_choice(
            "memory_format", memory_format, (torch.channels_last_3d, torch.contiguous_format)
        )
        for m in self.modules():
            if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d)):
                m.weight.data = m.weight.data.contiguous(memory_format=memory_format)
        self.volume_format = memory_format
        return self

    def forward(
        self,
        images: torch.Tensor,
        K: torch.Tensor,
        cam_T_world: torch.Tensor,
        planes: torch.Tensor,
        *,
        intermediates: bool | None = None,
    ) -> ATVSNetOutput:
        cfg = self.config
        B, V, H, W = _check_inputs(images, K, cam_T_world, planes, cfg.norm)
        images, K, cam_T_world, planes = _to_dtype(
            next(self.parameters(), None), images, K, cam_T_world, planes
        )
        images, seen = _mask_non_finite(
            images
        )  # (B, V, 3, H, W), (B, V, H, W): NaN/inf pixels -> 0
        _check_memory(cfg, B, V, H, W, planes.shape[1], images.device)
        intermediates = self.training if intermediates is None else intermediates
        size = (H, W)

        # 1. per-view features at 1/4 resolution, and the cameras of that grid
        high, low = zip(*(self.features(images[:, v]) for v in range(V)))  # V x (B, F, h, w)
        K4 = mvsgeom.scale_intrinsics(K.flatten(0, 1), 1 / STRIDE).unflatten(
            0, (B, V)
        )  # (B, V, 3, 3)
        pairs = [_Pair(n, K4, cam_T_world) for n in range(1, V)]

        # 2. per pair: CRM reference -> source, and source -> reference for d~_src
        filtered, stack_logits, disparity_src = [], [], []
        for p in pairs:
            volume, logits = self._regularize(
                high[0], high[p.n], planes, p.K_ref, p.K_src, p.src_T_ref, all_logits=intermediates
            )  # (B, b, D, h, w), 3 x (B, D, h, w) or ()
            filtered.append(volume)
            stack_logits.append(logits)
            if cfg.needs_source_disparity:
                volume, _ = self._regularize(
                    high[p.n], high[0], planes, p.K_src, p.K_ref, p.ref_T_src
                )
                disparity_src.append(
                    mvsgeom.expected_disparity(self.regularization.logits(volume), planes)
                )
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
            disparity_ref = [
                mvsgeom.expected_disparity(x, planes) for x in base_logits
            ]  # (B, 1, h, w)
            hulls = [self._hull(d, disparity_src, planes, K4, cam_T_world) for d in disparity_ref]
            refined = []
            for i, p in enumerate(pairs):
                j = 0 if shared else i
                refined.append(
                    self._refine(
                        p,
                        volumes[j],
                        base_logits[j],
                        disparity_ref[j],
                        disparity_src[i] if disparity_src else None,
                        hulls[j],
                        low,
                        planes,
                    )
                )
            del volumes
            final_logits = self.refinement.logits(self.aam2(refined))  # (B, D, h, w)

        disparity, probability = self._regress(
            final_logits, planes, size
        )  # (B, 1, H, W), (B, D, H, W)
        confidence = mvsgeom.confidence(probability, planes, disparity)
        del probability
        stacks = ()
        if intermediates:
            stacks = tuple(
                torch.stack(
                    [self._regress(logits[k], planes, size)[0] for logits in stack_logits], dim=1
                )
                for k in range(len(stack_logits[0]))
            )  # 3 x (B, N, 1, H, W)
        ref = seen[:, :1]  # (B, 1, H, W): a reference pixel that was NaN/inf gets no estimate
        disparity, confidence, initial = (
            torch.where(ref, x, torch.zeros_like(x)) for x in (disparity, confidence, initial)
        )
        stacks = tuple(torch.where(ref[:, None], x, torch.zeros_like(x)) for x in stacks)
        return ATVSNetOutput(
            disparity,
            disparity_to_depth(disparity)[0],
            confidence,
            initial,
            stacks,
            final_logits,
        )

    def _regularize(self, ref, src, planes, K_ref, K_src, src_T_ref, *, all_logits=False):
        """Concatenation volume of one ordered pair -> CRM; the 2F-channel volume dies here."""
        warped, _ = mvsgeom.plane_sweep(
            src,
            planes,
            K_ref,
            K_src,
            src_T_ref,
            ref_size=tuple(ref.shape[-2:]),
            chunk=self.config.sweep_chunk,
        )  # (B, F, D, h, w); invalid samples are 0
        cost = mvsgeom.concat_volume(ref, warped).contiguous(
            memory_format=self.volume_format
        )  # (B, 2F, D, h, w)
        del warped
        return self.regularization(cost, all_logits=all_logits)

    def _hull(self, disparity_ref, disparity_src, planes, K4, cam_T_world) -> torch.Tensor | None:
        """The visual hull over all V views (paper Eq. 7), ``(B, 1, D, h, w)``, if used."""
        if not self.config.uses_hull:
            return None
        views = torch.stack([disparity_ref, *disparity_src], dim=1)  # (B, V, 1, h, w)
        return mvsgeom.visual_hull(
            planes,
            views,
            K4,
            cam_T_world,
            invalid=self.config.hull_invalid,
            temperature=self.config.hull_temperature,
        )

    def _refine(
        self, pair, volume, logits, disparity_ref, disparity_src, hull, low, planes
    ) -> torch.Tensor:
        """Refinement of one pair: build its inputs (mvsgeom), return ``C^R (B, b, D, h, w)``."""
        cfg, inputs = self.config, self.config.refine_inputs
        photometric = geometric = None
        if cfg.uses_photometric:
            photometric = photometric_inputs(
                low[0],
                low[pair.n],
                planes,
                disparity_ref,
                pair.K_ref,
                pair.K_src,
                pair.src_T_ref,
                volume="V_p" in inputs,
                error="e_p" in inputs,
                chunk=cfg.sweep_chunk,
            )  # (B, Cp, D, h, w)
        if cfg.uses_geometric:
            geometric = geometric_inputs(
                disparity_ref,
                disparity_src,
                planes,
                pair.K_ref,
                pair.K_src,
                pair.src_T_ref,
                volume="V_g" in inputs,
                error="e_g" in inputs,
                sample_at=cfg.sample_at,
            )  # (B, Cg, D, h, w)
        return self.refinement(
            volume, logits, photometric=photometric, geometric=geometric, hull=hull
        )

    @staticmethod
    def _regress(logits: torch.Tensor, planes: torch.Tensor, size: tuple[int, int]):
        """Logits ``(B, D, h, w)`` -> upsampled to ``size`` (float32) -> softmax over D -> expectation:
        the disparity ``(B, 1, H, W)`` and the probability ``(B, D, H, W)``."""
        logits = F.interpolate(logits.float(), size=size, mode="bilinear", align_corners=False)
        return mvsgeom.expected_disparity(logits, planes, return_probability=True)


def inference_memory(
    config: ATVSNetConfig, *, batch: int, views: int, height: int, width: int, num_planes: int
) -> int:
    """A lower bound of the bytes an inference of ``ATVSNet(config)`` holds at its peak, float32: one
    pair's warped source features and concatenation volume (``3 F`` channels), the CRM's first level
    (``4 c``) and every pair's filtered volume (``c`` each), over ``D x H/4 x W/4`` cells.

    Example:
        >>> inference_memory(ATVSNetConfig.tiny(), batch=1, views=2, height=64, width=96, num_planes=32) // 1024
        2112
    """
    cells = batch * num_planes * -(-height // STRIDE) * -(-width // STRIDE)
    f, c = config.feature_channels, config.crm_channels
    return 4 * cells * (3 * f + 4 * c + (views - 1) * c)


@functools.lru_cache(maxsize=None)
def _total_memory(device: torch.device) -> int | None:
    """Total bytes of ``device`` (CUDA: the card's, else the host's physical memory), cached: no sync."""
    if device.type == "cuda":
        return int(torch.cuda.get_device_properties(device).total_memory)
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def disparity_to_depth(disparity: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth ``1 / d`` where the disparity is usable (else 0) and the mask: mvsgeom's safe
    inverse (``mvsgeom.depth_to_disparity``), which is its own inverse."""
    return mvsgeom.depth_to_disparity(disparity)


def _check_memory(
    config: ATVSNetConfig, B: int, V: int, H: int, W: int, D: int, device: torch.device
) -> None:
    """Refuse, naming ``planes``, an input whose cost volumes alone exceed the device's total memory."""
    needed = inference_memory(config, batch=B, views=V, height=H, width=W, num_planes=D)
    total = _total_memory(device)
    if total is not None and needed > total:
        raise ValueError(
            f"planes: D = {D} at {H}x{W} (B = {B}, V = {V}) needs at least "
            f"{mvsgeom.core.checks.format_bytes(needed)} for the cost volumes, more than the "
            f"{mvsgeom.core.checks.format_bytes(total)} of {device}; use fewer planes or a smaller size"
        )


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
    for bad, message in (
        (B < 1, f"batch size B must be >= 1, got {tuple(images.shape)}"),
        (V < 2, f"need V >= 2 views (a reference and a source), got V = {V}"),
        (
            H < M or W < M or H % M or W % M,
            f"H and W must be positive and divisible by {M} (at least {M}), got {H}x{W}",
        ),
        (
            norm in ("batch", "instance") and H * W < 2 * M * M,
            f"{H}x{W} is below the minimum size {M}x{2 * M} (or {2 * M}x{M}) for norm={norm!r}: the deepest 3-D level "
            f"would hold one cell per channel, which {norm} normalisation cannot normalise (norm='group' allows {M}x{M})",
        ),
        (
            not images.is_floating_point(),
            f"expected floating-point images (standardised per image, see mvsgeom."
            f"synthetic.standardize_images), got dtype {images.dtype}; convert first, e.g. images.float() / 255",
        ),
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
    bad = ~(torch.isfinite(planes) & (planes >= 0))
    if bool(bad.any()):
        raise ValueError(
            f"planes: expected finite disparities >= 0, got {int(bad.sum())} other entries "
            f"(e.g. {float(planes[bad][0])})"
        )
    mvsgeom.check_intrinsics(K=K)
    mvsgeom.check_rigid(cam_T_world=cam_T_world)
    return B, V, H, W
