"""Prediction: depth and confidence maps of a trained network per reference view of a scene
(``atvsnet predict``: :func:`predict_folder`, its files in ``docs/cli.md``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from atvsnet.pipelines.data import SceneDataset, collate, network_size
from atvsnet.nn.config import STRIDE, ATVSNetConfig
from atvsnet.nn.model import ATVSNet
from mvsgeom import disparity_to_depth
from atvsnet.pipelines.precision import autocast
from atvsnet.pipelines.rundir import write_json
from mvsgeom import Scene, resize_scene, with_plane_range
from mvsgeom.core.checks import check_memory
from atvsnet.pipelines.predictions import write_prediction
from mvsgeom.io import colorize, write_png

__all__ = [
    "Prediction",
    "predict_scene",
    "predict_folder",
    "inference_memory",
    "check_planes_memory",
]


@dataclasses.dataclass
class Prediction:
    """One reference view's result at the input size ``(H, W)``: ``depth`` (0 where there is no
    estimate), ``disparity`` and ``confidence`` (in [0, 1]), each ``(1, 1, H, W)``; the
    ``network_size`` ``(h, w)`` the network ran at; the ``disparity_range`` ``(d_min, d_max)`` of the planes."""

    depth: torch.Tensor
    disparity: torch.Tensor
    confidence: torch.Tensor
    network_size: tuple[int, int]
    disparity_range: tuple[float, float]


def predict_scene(
    model: ATVSNet,
    scene: Scene,
    *,
    num_planes: int | None = None,
    size: tuple[int, int] | None = None,
    protocol: str = "camera",
    device: torch.device | str = "cpu",
    precision: str = "auto",
) -> Prediction:
    """Run the network on one sample (view 0 the reference, the others its sources), resized to
    the network size (``mvsgeom.resize_scene``), planes over the protocol's range; the disparity and
    confidence come back to the input size bilinearly (``align_corners=False``), the depth is their
    ``1 / disparity``.

    Args:
        model: the network (used as is: put it in eval mode and on ``device`` first).
        scene: V >= 2 views at any size.
        num_planes: D (default ``model.config.num_planes``).
        size: network input size ``(h, w)``, multiples of 32 (default: ``network_size`` with ``model.config.max_side``).
        protocol: plane protocol (``mvsgeom.PLANE_PROTOCOLS``).
        device, precision: where to run, the ``atvsnet.pipelines.precision`` mode.

    Returns:
        :class:`Prediction` at the scene's size.
    """
    if scene.num_views < 2:
        raise ValueError(
            f"predict: scene {scene.source!r} has {scene.num_views} view(s); need a reference and a source"
        )
    D = int(num_planes or model.config.num_planes)
    H, W = scene.size
    net_hw = network_size((H, W), size, max_side=model.config.max_side)
    check_planes_memory(
        model.config, num_planes=D, size=net_hw, views=scene.num_views, device=device
    )
    scene = with_plane_range(scene, protocol)
    batch = collate([resize_scene(scene, net_hw)], D).to(device)
    with torch.no_grad(), autocast(precision, device):
        out = model(batch.images, batch.K, batch.cam_T_world, batch.planes, intermediates=False)
    disparity, conf = out.disparity.float(), out.confidence.float()  # (1, 1, h, w)
    if net_hw != (H, W):
        disparity = F.interpolate(disparity, size=(H, W), mode="bilinear", align_corners=False)
        conf = F.interpolate(conf, size=(H, W), mode="bilinear", align_corners=False)
    depth, ok = disparity_to_depth(disparity)
    r = scene.disparity_range[0].tolist()
    return Prediction(
        depth.cpu(),
        torch.where(ok, disparity, 0.0).cpu(),
        conf.clamp(0, 1).cpu(),
        net_hw,
        (float(r[0]), float(r[1])),
    )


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


def check_planes_memory(
    config: ATVSNetConfig,
    *,
    num_planes: int,
    size: tuple[int, int],
    views: int,
    batch: int = 1,
    device: Any = None,
    flag: str = "--num-planes",
) -> None:
    """Refuse, naming ``flag``, a plane count whose inference cost volumes
    (:func:`inference_memory`, a lower bound) would not fit in the memory ``device``
    has available now; the message gives the estimate.

    Example:
        >>> check_planes_memory(ATVSNetConfig.tiny(), num_planes=10**9, size=(64, 96), views=2)
        Traceback (most recent call last):
        ValueError: --num-planes 1000000000: the network at 64x96 with 2 views needs about ... available ...
    """
    needed = inference_memory(
        config, batch=batch, views=views, height=size[0], width=size[1], num_planes=num_planes
    )
    check_memory(
        needed,
        what=f"the network at {size[0]}x{size[1]} with {views} views",
        flag=f"{flag} {num_planes}",
        device=device,
    )


def predict_folder(
    model: ATVSNet,
    scene_path: str | Path,
    out: str | Path,
    *,
    views: int,
    num_planes: int | None = None,
    size: tuple[int, int] | None = None,
    protocol: str = "camera",
    format: str = "auto",
    device: torch.device | str = "cpu",
    progress: bool = True,
    precision: str = "auto",
    read_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Predict every reference view of a stored scene (its ``V - 1`` sources by ``pair.txt`` scores,
    else nearest by index) and write PFMs and PNGs under ``out``.

    Returns:
        The ``predictions.json`` content: per view name its sources, sizes and plane range.
    """
    if size is not None:
        network_size(size, size)  # a bad --size fails here, before any progress bar
    source = SceneDataset(
        [Path(scene_path)],
        num_views=views,
        format=format,
        sources="nearest",
        plane_protocol=None,
        reader_options=read_options,
    )
    out = Path(out)
    (out / "vis").mkdir(parents=True, exist_ok=True)
    records: dict[str, Any] = {}
    for i in tqdm(range(len(source)), desc="predict", unit="view", disable=not progress):
        scene = source.scene(i)
        name = scene.names[0]
        pred = predict_scene(
            model,
            scene,
            num_planes=num_planes,
            size=size,
            protocol=protocol,
            device=device,
            precision=precision,
        )
        write_prediction(out, name, pred.depth[0, 0], pred.confidence[0, 0])
        write_png(out / "vis" / f"{name}.png", colorize(pred.disparity[0, 0]))
        records[name] = {
            "sources": list(scene.names[1:]),
            "input_size": list(scene.size),
            "network_size": list(pred.network_size),
            "disparity_range": list(pred.disparity_range),
        }
    summary = {
        "scene": str(scene_path),
        "views": views,
        "protocol": protocol,
        "predictions": records,
    }
    write_json(summary, out / "predictions.json")
    return summary
