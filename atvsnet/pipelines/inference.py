"""The network commands as plain functions: :func:`run_evaluate`, :func:`run_predict`,
:func:`run_adapt` (``atvsnet evaluate`` / ``predict`` / ``adapt``). Their keywords are the fields of
:class:`~atvsnet.pipelines.options.EvaluateOptions`, ``PredictOptions`` and ``AdaptOptions``
(defaults and checks there, once); each loads its checkpoint once (:func:`load_for_inference`),
picks the plane count once (:func:`planes_for`) and refuses a plane count that cannot fit before
any work."""

from __future__ import annotations

from typing import Any

import torch

from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet
from atvsnet.pipelines.adapt import adapt_folder
from atvsnet.pipelines.checkpoint import (
    config_from_dict,
    load_checkpoint,
    model_from_checkpoint,
    training_planes,
)
from atvsnet.pipelines.distributed import select_device
from atvsnet.pipelines.evaluate import EvalResult, eval_source, evaluate, write_json
from atvsnet.pipelines.options import (
    AdaptOptions,
    EvaluateOptions,
    PredictOptions,
    parse_overrides,
)
from atvsnet.pipelines.predict import check_planes_memory, predict_folder

__all__ = ["load_for_inference", "planes_for", "run_evaluate", "run_predict", "run_adapt"]


def load_for_inference(
    checkpoint: str | None = None,
    *,
    overrides: list[str] | None = None,
    device: str = "auto",
    baseline: str = "model",
    seed: int = 0,
) -> tuple[ATVSNet | None, ATVSNetConfig | None, dict[str, Any] | None, torch.device]:
    """``(model, config, checkpoint dict, device)``: the checkpoint (``None``: the shipped default)
    with its ``--set`` overrides, on ``device``; ``baseline="untrained"``: fresh weights of its
    config (seeded); ``"median"`` without a checkpoint: no model at all."""
    dev = select_device(device)
    if checkpoint is None and baseline == "median":
        return None, None, None, dev
    ckpt = load_checkpoint(checkpoint)
    model, config = model_from_checkpoint(
        ckpt, overrides=parse_overrides(overrides, config_from_dict(ckpt["config"]))
    )
    if baseline == "untrained":
        torch.manual_seed(seed)
        model = ATVSNet(config).eval()
    return model.to(dev), config, ckpt, dev


def planes_for(num_planes: int | None, ckpt: dict[str, Any] | None, config) -> int | None:
    """D: ``num_planes`` if given, else the checkpoint's training D (the one default rule)."""
    return num_planes or training_planes(ckpt, config)


def run_evaluate(**settings: Any) -> EvalResult:
    """``atvsnet evaluate``: the metrics of a checkpoint (or a baseline) on a data set, written to
    ``out`` (JSON, atomically) when given; ``settings`` are :class:`EvaluateOptions` fields."""
    o = EvaluateOptions(**settings)
    model, config, ckpt, device = load_for_inference(
        o.checkpoint, overrides=o.overrides, device=o.device, baseline=o.baseline, seed=o.seed
    )
    source, size, _ = eval_source(
        o.data, views=o.views, size=o.size, start=o.start, synthetic=o.synthetic, read=o.read
    )
    describe = {
        "data": o.data,
        "views": o.views,
        "checkpoint": ckpt and ckpt["path"],
        "overrides": o.overrides,
        "source": source.describe(),
    }
    count = o.count if o.count is not None else (20 if o.data.startswith("synthetic") else None)
    D = planes_for(o.num_planes, ckpt, config)
    if config is not None and D and size:
        check_planes_memory(config, num_planes=D, size=size, views=o.views, device=device)
    result = evaluate(
        model,
        source,
        count=count,
        baseline=o.baseline,
        num_planes=D,
        size=size,
        protocol=o.planes,
        device=device,
        progress=o.progress,
        describe=describe,
        precision=o.precision,
    )
    if o.out:
        write_json(result, o.out)
    return result


def _network(o: PredictOptions) -> tuple[ATVSNet, dict[str, Any]]:
    """The model and the settings predict and adapt share (D, size, device, ...), checked."""
    model, config, ckpt, device = load_for_inference(
        o.checkpoint, overrides=o.overrides, device=o.device
    )
    D = planes_for(o.num_planes, ckpt, config)
    if o.size is not None and D:
        check_planes_memory(config, num_planes=D, size=o.size, views=o.views, device=device)
    common = dict(
        views=o.views,
        num_planes=D,
        size=o.size,
        protocol=o.planes,
        format=o.format,
        device=device,
        progress=o.progress,
        precision=o.precision,
        read_options=o.read,
    )
    return model, common


def run_predict(**settings: Any) -> dict[str, Any]:
    """``atvsnet predict``: depth and confidence maps of every reference view of ``scene`` in
    ``out`` (``adapt=STEPS``: :func:`run_adapt` with ``steps=STEPS``); returns ``predictions.json``'s
    content. ``settings`` are :class:`PredictOptions` fields."""
    o = PredictOptions(**settings)
    if o.adapt:
        return run_adapt(**{**settings, "adapt": 0, "steps": o.adapt})
    model, common = _network(o)
    return predict_folder(model, o.scene, o.out, **common)


def run_adapt(**settings: Any) -> dict[str, Any]:
    """``atvsnet adapt``: self-supervised fine-tuning on ``scene``, then its predictions with the
    adapted weights, ``out/adapted.pt`` and ``out/adapt.json`` (returned). ``settings`` are
    :class:`AdaptOptions` fields; ``precision`` holds for the adaptation and the prediction."""
    o = AdaptOptions(**settings)
    model, common = _network(o)
    return adapt_folder(
        model,
        o.scene,
        o.out,
        steps=o.steps,
        max_seconds=o.max_seconds,
        trainable=o.trainable,
        lr=o.lr,
        pseudo_weight=o.pseudo_weight,
        adapt_views=o.adapt_views,
        **common,
    )
