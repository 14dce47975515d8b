"""Test-time adaptation: fine-tune the network on the very scene it is to predict, without labels
(``atvsnet adapt``, ``atvsnet predict --adapt STEPS``; ``docs/cli.md``)."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import time
import types
from pathlib import Path
from typing import Any, Callable

import torch
from torch import nn
from torch.utils.checkpoint import checkpoint
from tqdm.auto import tqdm

from atvsnet.pipelines.checkpoint import save_weights
from atvsnet.pipelines.data import collate, network_size, pseudo_disparity
from atvsnet.nn.freeze import train_only, unfreeze
from atvsnet.nn.model import ATVSNet
from atvsnet.pipelines.precision import autocast
from atvsnet.pipelines.predict import predict_folder
from mvsgeom import (
    Scene,
    check_choice,
    resize_scene,
    select_nearest,
)
from mvsgeom import self_supervised_loss, with_plane_range
from mvsgeom.io import atomic_write, read_scene

__all__ = [
    "TRAINABLE",
    "ADAPT_LOSS",
    "AdaptResult",
    "AdaptDiverged",
    "adaptable_parameters",
    "adapt_scene",
    "adapt_folder",
    "pseudo_disparity",
    "STEPS",
    "LR",
    "ADAPT_VIEWS",
    "PSEUDO_WEIGHT",
]

TRAINABLE = ("all", "norm", "heads")
# the defaults of adapt_scene, adapt_folder, `atvsnet adapt`, `predict --adapt` and
# `reconstruct --adapt`, spelled here once: the step budget, Adam's rate, the views of an
# adaptation sample (reference/source pairs: the memory grows with them) and the weight of the
# pseudo-label term (1 beat 0 on the dev split, docs/training.md)
STEPS = 50
LR = 3e-4
ADAPT_VIEWS = 2
PSEUDO_WEIGHT = 1.0
# the loss options adaptation starts from (``loss_options`` updates them): no geometric-consistency
# term; with it, scenes the starting model gets right drift away (docs/training.md, "geometric term")
ADAPT_LOSS = types.MappingProxyType({"geometric_weight": 0.0})
_NORMS = (nn.modules.batchnorm._NormBase, nn.GroupNorm, nn.LayerNorm)


def adaptable_parameters(model: ATVSNet, trainable: str = "all") -> list[nn.Parameter]:
    """The parameters adaptation updates: ``"all"``, ``"norm"`` (the affine parameters of the
    normalisation layers) or ``"heads"`` (the CRM heads and the refined head); ValueError for
    another ``trainable`` or one that selects no parameter of this model.

    Example:
        >>> from atvsnet.nn.config import ATVSNetConfig
        >>> len(adaptable_parameters(ATVSNet(ATVSNetConfig.tiny()), "heads"))  # three CRM heads, the refined head
        4
    """
    check_choice("trainable", trainable, TRAINABLE)
    if trainable == "all":
        params = list(model.parameters())
    elif trainable == "norm":
        params = [
            p for m in model.modules() if isinstance(m, _NORMS) for p in m.parameters(recurse=False)
        ]
    else:
        params = [
            p for name, p in model.named_parameters() if {"head", "heads"} & set(name.split("."))
        ]
    if not params:
        raise ValueError(
            f"trainable={trainable!r}: this model has no such parameters "
            f"(norm={model.config.norm!r} layers may have no affine part); use 'all' or 'heads'"
        )
    return params


class AdaptDiverged(FloatingPointError):
    """Adaptation met a non-finite loss or weight; the model was restored to its last finite state."""


def _finite_state(model: nn.Module) -> bool:
    return bool(
        torch.stack(
            [torch.isfinite(t).all() for t in model.state_dict().values() if t.is_floating_point()]
        ).all()
    )


@dataclasses.dataclass
class AdaptResult:
    """What :func:`adapt_scene` returns: the adapted network (a copy, eval mode), one record per
    step (``step``, ``reference``, ``loss``, ``photometric``, ``geometric``, ``smoothness``,
    ``seconds`` since the start), the steps taken, the wall time and the network size ``(h, w)``."""

    model: ATVSNet
    history: list[dict[str, float]]
    steps: int
    seconds: float
    network_size: tuple[int, int]


def _sample(scene: Scene, ref: int, views: int, protocol: str) -> list[Scene]:
    """The ``views`` views around reference ``ref``, once with each of them first."""
    sample = scene.select(
        [ref] + select_nearest(scene.num_views, ref, views - 1, scene.pair_scores)
    )
    return [
        with_plane_range(sample.select([v] + [j for j in range(views) if j != v]), protocol)
        for v in range(views)
    ]


def adapt_scene(
    model: ATVSNet,
    scene: Scene,
    *,
    steps: int = STEPS,
    max_seconds: float | None = None,
    views: int | None = None,
    size: tuple[int, int] | None = None,
    num_planes: int | None = None,
    protocol: str = "camera",
    trainable: str = "all",
    lr: float = LR,
    loss_options: dict[str, Any] | None = None,
    outlier_percentile: float | None = None,
    prior_weight: float = 0.0,
    pseudo_weight: float = PSEUDO_WEIGHT,
    precision: str = "auto",
    gradient_checkpointing: bool = True,
    device: torch.device | str = "cpu",
    progress: bool = True,
    on_step: Callable[[dict[str, float], ATVSNet], None] | None = None,
) -> AdaptResult:
    """Fine-tune a copy of ``model`` (left untouched) on ``scene`` (V_scene >= 2 views) by Adam on
    ``mvsgeom.self_supervised_loss`` (``docs/cli.md``, "adapt"). Step ``i`` takes reference ``i mod V_scene``
    and its ``V - 1`` sources (``pair.txt`` scores, else nearest) of the scene resized once, and runs the
    network once per view of that sample as the reference, in batches of one (as ``predict``).

    Args:
        steps, max_seconds: the budgets (None: no time budget; the step that crosses it finishes).
        views, size, num_planes, protocol: V per sample (default ``min(V_scene, ADAPT_VIEWS)``:
            pairs), the network size (default ``predict``'s), D (default the config's), the plane
            protocol.
        trainable, lr, loss_options: what adapts (:func:`adaptable_parameters`), Adam's rate, the loss's
            keywords (updating :data:`ADAPT_LOSS`: the geometric term off).
        outlier_percentile, prior_weight: the mask and the prior from the starting prediction
            (``docs/training.md``, "Robust residual mask and priors"; None and 0: off).
        pseudo_weight: weight of the pseudo-label term: the L1 distance, relative to the label's
            mean, between the disparity and :func:`pseudo_disparity` (the scene's own
            ``classical_mvs`` depth where its consistency check keeps it; computed once per reference).
        precision: the network's autocast (``atvsnet.pipelines.precision``; ``"auto"``: bf16 on CUDA and
            on CPUs with AMX-BF16 units, else fp32); geometry and losses stay float32.
        gradient_checkpointing: recompute each per-reference forward in the backward pass instead of
            keeping its activations (peak memory about one forward's, for ~1.3x the time).
        device, progress: where to run, a tqdm bar.
        on_step: called after every step with its history record and the model being adapted
            (eval mode); its time is not counted in the budget.

    Raises:
        ValueError: bad budgets, weights or views (naming the argument).
        AdaptDiverged: a step gave a non-finite loss or weights; the message names the step, and the
            adapted model of the last finite step is in the exception's ``result``.

    Example:
        >>> from atvsnet.nn.config import ATVSNetConfig
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> model = ATVSNet(ATVSNetConfig.tiny())
        >>> scene = synthetic_scene(3, views=2, height=32, width=64)
        >>> r = adapt_scene(model, scene, steps=2, trainable="heads", progress=False)
        >>> r.steps, len(r.history), r.model is not model, all(math.isfinite(h["loss"]) for h in r.history)
        (2, 2, True, True)
    """
    V = min(scene.num_views, ADAPT_VIEWS) if views is None else int(views)
    for bad, message in (
        (
            scene.num_views < 2,
            f"adapt: scene {scene.source!r} has {scene.num_views} view(s); need at least 2",
        ),
        (
            isinstance(steps, bool) or not isinstance(steps, int),
            f"steps: expected an int, got {steps!r}",
        ),
        (
            isinstance(steps, int) and steps < 0,
            f"steps: expected a non-negative step budget, got {steps}",
        ),
        (
            not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0),
            f"lr: expected a finite rate > 0, got {lr!r}",
        ),
        (
            not (math.isfinite(pseudo_weight) and pseudo_weight >= 0),
            f"pseudo_weight: expected a finite weight >= 0, got {pseudo_weight}",
        ),
        (
            max_seconds is not None and not max_seconds > 0,
            f"max_seconds: expected a positive time budget, got {max_seconds}",
        ),
        (
            outlier_percentile is not None and not 0.0 < outlier_percentile <= 100.0,
            f"outlier_percentile: expected a percentile in (0, 100], got {outlier_percentile}",
        ),
        (
            not prior_weight >= 0,
            f"prior_weight: expected a non-negative weight, got {prior_weight}",
        ),
        (
            not 2 <= V <= scene.num_views,
            f"views: expected 2 .. {scene.num_views} (the scene's views), got {views}",
        ),
    ):
        if bad:
            raise ValueError(message)
    D, net_hw = (
        int(num_planes or model.config.num_planes),
        network_size(scene.size, size, max_side=model.config.max_side),
    )
    small = resize_scene(scene, net_hw)
    adapted = copy.deepcopy(model).to(device).eval()  # eval: as predict runs it (no dropout)
    opt = torch.optim.Adam(train_only(adapted, adaptable_parameters(adapted, trainable)), lr=lr)
    anchored = outlier_percentile is not None or prior_weight > 0
    start_net = copy.deepcopy(adapted) if anchored else None  # the starting model, for d0 and c0
    initial: dict[
        int, tuple[torch.Tensor, torch.Tensor]
    ] = {}  # ref -> starting (disparity, confidence)
    pseudo: dict[int, torch.Tensor] = {}  # ref -> (1, 1, h, w) pseudo-label disparity, 0 = none

    def run(net: ATVSNet, images, K, cam_T_world, planes) -> tuple[torch.Tensor, torch.Tensor]:
        with autocast(precision, device):
            out = net(images, K, cam_T_world, planes, intermediates=False)
        return out.disparity.float(), out.confidence.float()

    def forward(net: ATVSNet, samples: list[Scene]) -> tuple[torch.Tensor, torch.Tensor]:
        outs = []
        for one in (
            samples
        ):  # one forward per reference, batch of 1 as predict (batch norms see one sample)
            batch = collate([one], D).to(device)
            args = (net, batch.images, batch.K, batch.cam_T_world, batch.planes)
            grad = torch.is_grad_enabled() and gradient_checkpointing
            outs.append(checkpoint(run, *args, use_reentrant=False) if grad else run(*args))
        # (1, V, 1, h, w) disparities and confidences: view v's, v the reference
        return tuple(torch.stack([o[k] for o in outs], 1) for k in (0, 1))

    last_good = copy.deepcopy(adapted.state_dict())

    history: list[dict[str, float]] = []
    bar = tqdm(total=steps, desc="adapt", unit="step", disable=not progress)
    start = time.perf_counter()
    for step in range(steps):
        ref = step % small.num_views
        samples = _sample(small, ref, V, protocol)
        if anchored and ref not in initial:
            with torch.no_grad():
                initial[ref] = forward(start_net, samples)
        disparity, _ = forward(adapted, samples)
        first = collate(samples[:1], D).to(device)  # rgb: (1, V, 3, h, w) in [0, 1]
        extra = (
            {}
            if outlier_percentile is None
            else {"initial_disparities": initial[ref][0], "outlier_percentile": outlier_percentile}
        )
        loss = self_supervised_loss(
            first.rgb,
            disparity,
            first.K,
            first.cam_T_world,
            **{**ADAPT_LOSS, **(loss_options or {}), **extra},
        )
        total = loss.total
        if prior_weight > 0:
            d0, c0 = initial[ref]
            total = total + prior_weight * (
                (1 - c0) * (disparity - d0).abs()
            ).mean() / d0.mean().clamp_min(1e-6)
        if pseudo_weight > 0:
            if ref not in pseudo:
                pseudo[ref] = pseudo_disparity(samples[0], D).float().to(device)
            label = pseudo[ref]
            has = label > 0
            if bool(has.any()):
                err = torch.where(has, (disparity[:, 0] - label).abs(), torch.zeros_like(label))
                total = total + pseudo_weight * err.sum() / has.sum() / label[has].mean()
        if not torch.isfinite(total):
            adapted.load_state_dict(last_good)
            raise _diverged(
                f"step {step + 1}: the loss is {float(total.detach())}",
                adapted,
                history,
                start,
                net_hw,
            )
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        if not _finite_state(adapted):
            adapted.load_state_dict(last_good)
            raise _diverged(
                f"step {step + 1}: the weights became non-finite (lr {lr} too high?)",
                adapted,
                history,
                start,
                net_hw,
            )
        last_good = copy.deepcopy(adapted.state_dict())
        seconds = time.perf_counter() - start
        rec = {
            "step": step + 1,
            "reference": ref,
            "loss": float(total.detach()),
            **{
                k: float(getattr(loss, k).detach())
                for k in ("photometric", "geometric", "smoothness")
            },
            "seconds": seconds,
        }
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
    unfreeze(adapted)
    return AdaptResult(adapted.eval(), history, len(history), time.perf_counter() - start, net_hw)


def _diverged(what: str, model: ATVSNet, history: list, start: float, net_hw) -> AdaptDiverged:
    unfreeze(model)
    error = AdaptDiverged(
        f"adapt diverged at {what}; kept the weights of the last finite step ({len(history)} steps)"
    )
    error.result = AdaptResult(
        model.eval(), history, len(history), time.perf_counter() - start, net_hw
    )
    return error


def adapt_folder(
    model: ATVSNet,
    scene_path: str | Path,
    out: str | Path,
    *,
    views: int,
    steps: int = STEPS,
    max_seconds: float | None = None,
    size: tuple[int, int] | None = None,
    num_planes: int | None = None,
    protocol: str = "camera",
    format: str = "auto",
    trainable: str = "all",
    lr: float = LR,
    pseudo_weight: float = PSEUDO_WEIGHT,
    adapt_views: int = ADAPT_VIEWS,
    precision: str = "auto",
    device: torch.device | str = "cpu",
    progress: bool = True,
    read_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Adapt on a stored scene (all its views), then predict it as ``predict`` does, plus
    ``OUT/adapted.pt`` (the adapted weights) and ``OUT/adapt.json``, whose content it returns
    (options, per-step losses, seconds, the predictions summary). Adaptation samples have
    ``min(adapt_views, views)`` views (default 2: reference/source pairs, with gradient
    checkpointing ~2 GB at 256x320; memory grows with the views of a sample, not of the scene);
    prediction uses ``views``."""
    scene = read_scene(
        Path(scene_path), format=format, load_depth=protocol != "camera", **dict(read_options or {})
    )
    if adapt_views < 2:
        raise ValueError(f"adapt_views: expected >= 2, got {adapt_views}")
    result = adapt_scene(
        model,
        scene,
        steps=steps,
        max_seconds=max_seconds,
        views=min(views, adapt_views),
        size=size,
        num_planes=num_planes,
        protocol=protocol,
        trainable=trainable,
        lr=lr,
        pseudo_weight=pseudo_weight,
        precision=precision,
        device=device,
        progress=progress,
    )
    out = Path(out)
    save_weights(
        result.model.config,
        result.model.state_dict(),
        out / "adapted.pt",
        step=result.steps,
        note=f"test-time adapted on {scene_path}",
    )
    summary = predict_folder(
        result.model,
        scene_path,
        out,
        views=views,
        num_planes=num_planes,
        size=size,
        protocol=protocol,
        format=format,
        device=device,
        progress=progress,
        precision=precision,
        read_options=read_options,
    )
    record = {
        "scene": str(scene_path),
        "views": views,
        "adapt_views": min(views, adapt_views),
        "steps": result.steps,
        "seconds": result.seconds,
        "trainable": trainable,
        "lr": lr,
        "pseudo_weight": pseudo_weight,
        "precision": precision,
        "network_size": list(result.network_size),
        "protocol": protocol,
        "history": result.history,
        "predictions": summary["predictions"],
    }
    with atomic_write(out / "adapt.json") as f:
        f.write((json.dumps(record, indent=2) + "\n").encode())
    return record
