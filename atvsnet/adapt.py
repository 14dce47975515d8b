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
from tqdm.auto import tqdm

from atvsnet.checkpoint import save_weights
from atvsnet.data import collate, network_size
from atvsnet.freeze import train_only, unfreeze
from atvsnet.model import ATVSNet
from atvsnet.precision import autocast
from atvsnet.predict import predict_folder
from mvsgeom import Scene, check_choice, resize_scene, select_nearest, self_supervised_loss, with_plane_range
from mvsgeom.io import read_scene

__all__ = ["TRAINABLE", "ADAPT_LOSS", "AdaptResult", "adaptable_parameters", "adapt_scene", "adapt_folder"]

TRAINABLE = ("all", "norm", "heads")
# the loss options adaptation starts from (``loss_options`` updates them): no geometric-consistency
# term; with it, scenes the starting model gets right drift away (docs/training.md, "geometric term")
ADAPT_LOSS = types.MappingProxyType({"geometric_weight": 0.0})
_NORMS = (nn.modules.batchnorm._NormBase, nn.GroupNorm, nn.LayerNorm)


def adaptable_parameters(model: ATVSNet, trainable: str = "all") -> list[nn.Parameter]:
    """The parameters adaptation updates: ``"all"``, ``"norm"`` (the affine parameters of the
    normalisation layers) or ``"heads"`` (the CRM heads and the refined head); ValueError for
    another ``trainable`` or one that selects no parameter of this model.

    Example:
        >>> from atvsnet.config import ATVSNetConfig
        >>> len(adaptable_parameters(ATVSNet(ATVSNetConfig.tiny()), "heads"))  # three CRM heads, the refined head
        4
    """
    check_choice("trainable", trainable, TRAINABLE)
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
    sample = scene.select([ref] + select_nearest(scene.num_views, ref, views - 1, scene.pair_scores))
    return [with_plane_range(sample.select([v] + [j for j in range(views) if j != v]), protocol) for v in range(views)]


def adapt_scene(
    model: ATVSNet, scene: Scene, *, steps: int = 50, max_seconds: float | None = None, views: int | None = None,
    size: tuple[int, int] | None = None, num_planes: int | None = None, protocol: str = "camera",
    trainable: str = "all", lr: float = 3e-4, loss_options: dict[str, Any] | None = None,
    outlier_percentile: float | None = None, prior_weight: float = 0.0, bf16: bool = False,
    device: torch.device | str = "cpu", progress: bool = True,
    on_step: Callable[[dict[str, float], ATVSNet], None] | None = None,
) -> AdaptResult:
    """Fine-tune a copy of ``model`` (left untouched) on ``scene`` (V_scene >= 2 views) by Adam on
    ``mvsgeom.self_supervised_loss`` (``docs/cli.md``, "adapt"). Step ``i`` takes reference ``i mod V_scene``
    and its ``V - 1`` sources (``pair.txt`` scores, else nearest) of the scene resized once, and runs the
    network once per view of that sample as the reference, in batches of one (as ``predict``).

    Args:
        steps, max_seconds: the budgets (None: no time budget; the step that crosses it finishes).
        views, size, num_planes, protocol: V per sample (default ``min(V_scene, 3)``), the network size
            (default ``predict``'s), D (default the config's), the plane protocol.
        trainable, lr, loss_options: what adapts (:func:`adaptable_parameters`), Adam's rate, the loss's
            keywords (updating :data:`ADAPT_LOSS`: the geometric term off).
        outlier_percentile, prior_weight: the mask and the prior from the starting prediction
            (``docs/training.md``, "Robust residual mask and priors"; None and 0: off).
        bf16, device, progress: bfloat16 autocast for the network, where to run, a tqdm bar.
        on_step: called after every step with its history record and the model being adapted
            (eval mode); its time is not counted in the budget.

    Example:
        >>> from atvsnet.config import ATVSNetConfig
        >>> from mvsgeom.synthetic import synthetic_scene
        >>> model = ATVSNet(ATVSNetConfig.tiny())
        >>> scene = synthetic_scene(3, views=2, height=32, width=64)
        >>> r = adapt_scene(model, scene, steps=2, trainable="heads", progress=False)
        >>> r.steps, len(r.history), r.model is not model, all(math.isfinite(h["loss"]) for h in r.history)
        (2, 2, True, True)
    """
    V = min(scene.num_views, 3) if views is None else int(views)
    for bad, message in (
        (scene.num_views < 2, f"adapt: scene {scene.source!r} has {scene.num_views} view(s); need at least 2"),
        (steps < 0, f"steps: expected a non-negative step budget, got {steps}"),
        (max_seconds is not None and not max_seconds > 0, f"max_seconds: expected a positive time budget, got "
                                                          f"{max_seconds}"),
        (outlier_percentile is not None and not 0.0 < outlier_percentile <= 100.0,
         f"outlier_percentile: expected a percentile in (0, 100], got {outlier_percentile}"),
        (not prior_weight >= 0, f"prior_weight: expected a non-negative weight, got {prior_weight}"),
        (not 2 <= V <= scene.num_views, f"views: expected 2 .. {scene.num_views} (the scene's views), got {views}"),
    ):
        if bad:
            raise ValueError(message)
    D, net_hw = int(num_planes or model.config.num_planes), network_size(scene.size, size, max_side=model.config.max_side)
    small = resize_scene(scene, net_hw)
    adapted = copy.deepcopy(model).to(device).eval()  # eval: as predict runs it (no dropout)
    opt = torch.optim.Adam(train_only(adapted, adaptable_parameters(adapted, trainable)), lr=lr)
    anchored = outlier_percentile is not None or prior_weight > 0
    start_net = copy.deepcopy(adapted) if anchored else None  # the starting model, for d0 and c0
    initial: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}  # ref -> starting (disparity, confidence)

    def forward(net: ATVSNet, samples: list[Scene]) -> tuple[torch.Tensor, torch.Tensor]:
        outs = []
        for one in samples:  # one forward per reference, batch of 1 as predict (batch norms see one sample)
            batch = collate([one], D).to(device)
            with autocast("bf16" if bf16 else "fp32", device):
                outs.append(net(batch.images, batch.K, batch.cam_T_world, batch.planes, intermediates=False))
        # (1, V, 1, h, w) disparities and confidences: view v's, v the reference
        return tuple(torch.stack([getattr(o, k).float() for o in outs], 1) for k in ("disparity", "confidence"))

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
        extra = {} if outlier_percentile is None else {"initial_disparities": initial[ref][0],
                                                       "outlier_percentile": outlier_percentile}
        loss = self_supervised_loss(first.rgb, disparity, first.K, first.cam_T_world,
                                    **{**ADAPT_LOSS, **(loss_options or {}), **extra})
        total = loss.total
        if prior_weight > 0:
            d0, c0 = initial[ref]
            total = total + prior_weight * ((1 - c0) * (disparity - d0).abs()).mean() / d0.mean().clamp_min(1e-6)
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        seconds = time.perf_counter() - start
        rec = {"step": step + 1, "reference": ref, "loss": float(total.detach()),
               **{k: float(getattr(loss, k).detach()) for k in ("photometric", "geometric", "smoothness")},
               "seconds": seconds}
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


def adapt_folder(
    model: ATVSNet, scene_path: str | Path, out: str | Path, *, views: int, steps: int = 50,
    max_seconds: float | None = None, size: tuple[int, int] | None = None, num_planes: int | None = None,
    protocol: str = "camera", format: str = "auto", trainable: str = "all", lr: float = 3e-4, bf16: bool = False,
    device: torch.device | str = "cpu", progress: bool = True, read_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Adapt on a stored scene (all its views), then predict it as ``predict`` does, plus
    ``OUT/adapted.pt`` (the adapted weights) and ``OUT/adapt.json``, whose content it returns
    (options, per-step losses, seconds, the predictions summary)."""
    scene = read_scene(Path(scene_path), format=format, load_depth=protocol != "camera", **dict(read_options or {}))
    result = adapt_scene(model, scene, steps=steps, max_seconds=max_seconds, views=views, size=size,
                         num_planes=num_planes, protocol=protocol, trainable=trainable, lr=lr, bf16=bf16,
                         device=device, progress=progress)
    out = Path(out)
    save_weights(result.model.config, result.model.state_dict(), out / "adapted.pt", step=result.steps,
                 note=f"test-time adapted on {scene_path}")
    summary = predict_folder(result.model, scene_path, out, views=views, num_planes=num_planes, size=size,
                             protocol=protocol, format=format, device=device, progress=progress,
                             read_options=read_options)
    record = {"scene": str(scene_path), "views": views, "steps": result.steps, "seconds": result.seconds,
              "trainable": trainable, "lr": lr, "bf16": bf16, "network_size": list(result.network_size),
              "protocol": protocol, "history": result.history, "predictions": summary["predictions"]}
    (out / "adapt.json").write_text(json.dumps(record, indent=2) + "\n")
    return record
