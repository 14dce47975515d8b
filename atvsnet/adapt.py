"""Test-time adaptation: fine-tune the network on the very scene it is to predict, without labels.

``atvsnet adapt --checkpoint CKPT --scene DIR --out OUT`` (or ``atvsnet predict ... --adapt STEPS``)
runs :func:`adapt_scene` and then ``predict``'s protocol with the adapted weights, writing

* ``OUT/adapted.pt``: the adapted weights (a slim checkpoint ``load_model`` reads);
* ``OUT/depth/``, ``OUT/confidence/``, ``OUT/vis/``, ``OUT/predictions.json``: as ``predict``;
* ``OUT/adapt.json``: the options, the loss per step and the time taken.

Protocol (:func:`adapt_scene`): the scene is resized once to the network size (as ``predict``
does). Step ``i`` takes reference ``r = i mod V_scene`` (every view in turn) and its ``V - 1``
sources (``pair.txt`` scores, else nearest by index); the network runs once per view of that
sample with that view as the reference (batches of one, as ``predict``), and the loss is
``mvsgeom.self_supervised_loss`` over the sample: photometric reconstruction (SSIM + L1, min
over sources, auto-mask; optionally minus the pixels worst at the starting prediction),
geometric consistency between the ``V`` predictions, edge-aware smoothness (optionally plus a
confidence-weighted prior towards the starting prediction). Images in the loss are the resized RGB in [0, 1]; the network sees them
standardised. Adam, a fixed learning rate, a step and / or a time budget. No ground truth is
read (the plane protocol may use it, as ``predict``'s does).

What adapts (``trainable``): ``"all"`` weights, ``"norm"`` the affine parameters of the
normalisation layers (none when the config's norms have no affine part: an error then), or
``"heads"`` the 3-D output heads (the CRM heads and the refined head). This module does no
geometry: the warps are mvsgeom's.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, Callable

import torch
from torch import nn

from atvsnet.data import collate, network_size
from atvsnet.model import ATVSNet
from atvsnet.precision import autocast
from mvsgeom import Scene, resize_scene, select_nearest, self_supervised_loss, with_plane_range

__all__ = ["TRAINABLE", "AdaptResult", "adaptable_parameters", "adapt_scene", "adapt_folder"]

TRAINABLE = ("all", "norm", "heads")
_NORMS = (nn.modules.batchnorm._NormBase, nn.GroupNorm, nn.LayerNorm)


def adaptable_parameters(model: ATVSNet, trainable: str = "all") -> list[nn.Parameter]:
    """The parameters test-time adaptation updates (``trainable`` in :data:`TRAINABLE`).

    Raises:
        ValueError: unknown ``trainable``, or it selects no parameter in this model.

    Example:
        >>> from atvsnet.config import ATVSNetConfig
        >>> model = ATVSNet(ATVSNetConfig.tiny())
        >>> len(adaptable_parameters(model, "heads"))  # three CRM heads and the refined head
        4
    """
    if trainable not in TRAINABLE:
        raise ValueError(f"trainable: expected one of {TRAINABLE}, got {trainable!r}")
    if trainable == "all":
        params = list(model.parameters())
    elif trainable == "norm":
        params = [p for m in model.modules() if isinstance(m, _NORMS) for p in m.parameters(recurse=False)]
    else:
        params = [p for name, p in model.named_parameters() if {"head", "heads"} & set(name.split("."))]
    if not params:
        raise ValueError(f"trainable={trainable!r}: this model has no such parameters "
                         f"(norm={model.config.norm!r} layers may have no affine part); use 'all' or 'heads'")
    return params


@dataclasses.dataclass
class AdaptResult:
    """What :func:`adapt_scene` returns.

    Attributes:
        model: the adapted network (a copy; eval mode).
        history: one record per step: ``step``, ``reference``, ``loss``, ``photometric``,
            ``geometric``, ``smoothness``, ``seconds`` (since the start).
        steps: steps taken.
        seconds: wall time of the adaptation.
        network_size: ``(h, w)`` it ran at.
    """

    model: ATVSNet
    history: list[dict[str, float]]
    steps: int
    seconds: float
    network_size: tuple[int, int]


def _sample(scene: Scene, ref: int, views: int, protocol: str) -> list[Scene]:
    """The ``views`` views around reference ``ref``, once with each of them first."""
    chosen = [ref] + select_nearest(scene.num_views, ref, views - 1, scene.pair_scores)
    sample = scene.select(chosen)
    out = []
    for v in range(views):
        order = [v] + [j for j in range(views) if j != v]
        out.append(with_plane_range(sample.select(order), protocol))
    return out


def adapt_scene(
    model: ATVSNet,
    scene: Scene,
    *,
    steps: int = 50,
    max_seconds: float | None = None,
    views: int | None = None,
    size: tuple[int, int] | None = None,
    num_planes: int | None = None,
    protocol: str = "camera",
    trainable: str = "all",
    lr: float = 3e-4,
    loss_options: dict[str, Any] | None = None,
    outlier_percentile: float | None = None,
    prior_weight: float = 0.0,
    bf16: bool = False,
    device: torch.device | str = "cpu",
    progress: bool = True,
    on_step: Callable[[dict[str, float], ATVSNet], None] | None = None,
) -> AdaptResult:
    """Fine-tune a copy of ``model`` on ``scene`` with the self-supervised multi-view loss.

    Args:
        model: the network (left untouched; a copy adapts).
        scene: the scene to be predicted, V_scene >= 2 views (ground truth is not used).
        steps: step budget (>= 0).
        max_seconds: time budget; stops after the step that crosses it (None: steps only).
        views: views per sample V (default ``min(V_scene, 3)``).
        size: network size ``(h, w)`` (multiples of 32; default ``predict``'s nearest multiples).
        num_planes: D (default ``model.config.num_planes``).
        protocol: plane protocol (``mvsgeom.PLANE_PROTOCOLS``).
        trainable: ``"all"``, ``"norm"`` or ``"heads"`` (:func:`adaptable_parameters`).
        lr: Adam learning rate.
        loss_options: keyword options of ``mvsgeom.self_supervised_loss`` (weights, ...).
        outlier_percentile: robust residual mask: drop from the photometric term the pixels
            whose error at the *starting* prediction (the model before adaptation, run once
            per sample) is above this percentile (``self_supervised_loss``'s option of that
            name). None: off. 90 with ``prior_weight`` 0.3 keeps every scene of the synthetic
            test split within +1 % of its starting L1_rel but halves the gain on the real
            demon pairs (docs/training.md), so it is not the default.
        prior_weight: weight of a prior keeping the adapted disparity near the starting one
            where the starting model is unsure: ``mean((1 - c0) |d - d0|) / mean(d0)`` with
            ``d0``, ``c0`` the starting disparity and confidence (0: off).
        bf16: run the network under ``torch.autocast(dtype=torch.bfloat16)`` (the loss stays fp32).
        device: where to run.
        progress: show a tqdm bar with the loss.
        on_step: called after every step with that step's history record and the model being
            adapted (in eval mode; e.g. to evaluate it, under ``torch.no_grad()``); its time is
            not counted in the budget.

    Returns:
        :class:`AdaptResult`.

    Example:
        >>> from atvsnet.config import ATVSNetConfig
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> model = ATVSNet(ATVSNetConfig.tiny())
        >>> scene = synthetic_scene(3, views=2, height=32, width=64)
        >>> r = adapt_scene(model, scene, steps=2, trainable="heads", progress=False)
        >>> r.steps, len(r.history), r.model is not model, all(math.isfinite(h["loss"]) for h in r.history)
        (2, 2, True, True)
    """
    if scene.num_views < 2:
        raise ValueError(f"adapt: scene {scene.source!r} has {scene.num_views} view(s); need at least 2")
    if steps < 0:
        raise ValueError(f"steps: expected a non-negative step budget, got {steps}")
    if max_seconds is not None and not max_seconds > 0:
        raise ValueError(f"max_seconds: expected a positive time budget, got {max_seconds}")
    if outlier_percentile is not None and not 0.0 < outlier_percentile <= 100.0:
        raise ValueError(f"outlier_percentile: expected a percentile in (0, 100], got {outlier_percentile}")
    if not prior_weight >= 0:
        raise ValueError(f"prior_weight: expected a non-negative weight, got {prior_weight}")
    V = min(scene.num_views, 3) if views is None else int(views)
    if not 2 <= V <= scene.num_views:
        raise ValueError(f"views: expected 2 .. {scene.num_views} (the scene's views), got {views}")
    D = int(num_planes or model.config.num_planes)
    net_hw = network_size(scene.size, size)
    small = resize_scene(scene, net_hw)
    adapted = copy.deepcopy(model).to(device)
    params = adaptable_parameters(adapted, trainable)
    keep = {id(p) for p in params}
    for p in adapted.parameters():
        p.requires_grad_(id(p) in keep)
    opt = torch.optim.Adam(params, lr=lr)
    adapted.eval()  # the network as predict runs it (norms use the sample's statistics; no dropout)
    from tqdm.auto import tqdm

    history: list[dict[str, float]] = []
    start = time.perf_counter()
    bar = tqdm(total=steps, desc="adapt", unit="step", disable=not progress)
    step = 0
    initial: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}  # ref -> starting (disparity, confidence)
    anchored = outlier_percentile is not None or prior_weight > 0

    def forward(samples):
        disp, conf = [], []
        for one in samples:  # one forward per reference, batch of 1 as predict (batch norms see one sample)
            batch = collate([one], D).to(device)
            with autocast("bf16" if bf16 else "fp32", torch.device(device).type):
                out = adapted(batch.images, batch.K, batch.cam_T_world, batch.planes, intermediates=False)
            disp.append(out.disparity.float())  # (1, 1, h, w)
            conf.append(out.confidence.float())
        return torch.stack(disp, 1), torch.stack(conf, 1)  # (1, V, 1, h, w): view v's, v the reference

    while step < steps:
        ref = step % small.num_views
        samples = _sample(small, ref, V, protocol)
        if anchored and ref not in initial:
            if step > 0:  # first visit after updates: the starting model is the one passed in
                keep_model, was_training, adapted = adapted, model.training, model.to(device).eval()
            with torch.no_grad():
                initial[ref] = tuple(t.detach() for t in forward(samples))
            if step > 0:
                model.train(was_training)
                adapted = keep_model
        disparity, _ = forward(samples)
        first = samples[0]
        images = first.images[None].float().to(device)  # (1, V, 3, h, w) in [0, 1], sample order
        extra = {}
        if outlier_percentile is not None:
            extra = {"initial_disparities": initial[ref][0], "outlier_percentile": outlier_percentile}
        loss = self_supervised_loss(images, disparity, first.K[None].float().to(device),
                                    first.cam_T_world[None].float().to(device), **{**(loss_options or {}), **extra})
        total = loss.total
        if prior_weight > 0:
            d0, c0 = initial[ref]
            total = total + prior_weight * ((1 - c0) * (disparity - d0).abs()).mean() / d0.mean().clamp_min(1e-6)
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        step += 1
        seconds = time.perf_counter() - start
        parts = {k: float(getattr(loss, k).detach()) for k in ("photometric", "geometric", "smoothness")}
        parts = {"total": float(total.detach()), **parts}
        rec = {"step": step, "reference": ref, "loss": parts.pop("total"), **parts, "seconds": seconds}
        history.append(rec)
        bar.set_postfix(loss=f"{rec['loss']:.4f}")
        bar.update(1)
        if on_step is not None:
            paused = time.perf_counter()
            on_step(rec, adapted)
            start += time.perf_counter() - paused  # the callback's time is not the adaptation's
        if max_seconds is not None and seconds >= max_seconds:
            break
    bar.close()
    adapted.eval()
    for p in adapted.parameters():
        p.requires_grad_(True)
    return AdaptResult(adapted, history, step, time.perf_counter() - start, net_hw)


def adapt_folder(
    model: ATVSNet,
    scene_path: str | Path,
    out: str | Path,
    *,
    views: int,
    steps: int = 50,
    max_seconds: float | None = None,
    size: tuple[int, int] | None = None,
    num_planes: int | None = None,
    protocol: str = "camera",
    format: str = "auto",
    trainable: str = "all",
    lr: float = 3e-4,
    bf16: bool = False,
    device: torch.device | str = "cpu",
    progress: bool = True,
    read_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Adapt on a stored scene (all its views), save the weights, predict with ``predict``'s layout.

    Returns:
        The ``adapt.json`` content (options, per-step losses, seconds, the predictions summary).
    """
    from atvsnet.checkpoint import FORMAT, config_to_dict, save_atomic
    from mvsgeom.io import read_scene
    from atvsnet.predict import predict_folder

    scene = read_scene(Path(scene_path), format=format, load_depth=protocol != "camera", **dict(read_options or {}))
    result = adapt_scene(model, scene, steps=steps, max_seconds=max_seconds, views=views, size=size,
                         num_planes=num_planes, protocol=protocol, trainable=trainable, lr=lr, bf16=bf16,
                         device=device, progress=progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save_atomic({"format": FORMAT, "config": config_to_dict(result.model.config),
                 "model": {k: v.detach().cpu().clone() for k, v in result.model.state_dict().items()},
                 "step": result.steps, "train": None, "note": f"test-time adapted on {scene_path}"},
                out / "adapted.pt")
    summary = predict_folder(result.model, scene_path, out, views=views, num_planes=num_planes, size=size,
                             protocol=protocol, format=format, device=device, progress=progress,
                             read_options=read_options)
    record = {"scene": str(scene_path), "views": views, "steps": result.steps, "seconds": result.seconds,
              "trainable": trainable, "lr": lr, "bf16": bf16, "network_size": list(result.network_size),
              "protocol": protocol, "history": result.history, "predictions": summary["predictions"]}
    (out / "adapt.json").write_text(json.dumps(record, indent=2) + "\n")
    return record
