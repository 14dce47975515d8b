"""predict: PFM / PNG outputs per reference view, and evaluate's numbers recomputed from them."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from atvsnet.pipelines.checkpoint import FORMAT, config_to_dict, save_atomic
from atvsnet.cli import main
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet
from conftest import DEMON_PAIRS


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """An untrained tiny network (seeded) stored as a checkpoint that predicts with D = 8."""
    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.tiny())
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_atomic(
        {
            "format": FORMAT,
            "config": config_to_dict(model.config),
            "model": model.state_dict(),
            "step": 0,
            "train": {"num_planes": 8, "height": 32, "width": 64},
        },
        path,
    )
    return path


@pytest.fixture(scope="module")
def mvsnet_scene(tmp_path_factory) -> Path:
    """A 3-view MVSNet folder at 40x56 (not a multiple of 32: predict must resize)."""
    from mvsgeom.io import write_mvsnet
    from mvsgeom.synthetic import synthetic_scene

    root = tmp_path_factory.mktemp("scene")
    write_mvsnet(
        root,
        synthetic_scene(7, views=3, height=40, width=56, natural_textures=0, num_objects=(1, 3)),
    )
    return root


def read_pfm_numpy(path: Path) -> np.ndarray:
    """A PFM reader written from the format's definition (independent of mvsgeom.io)."""
    data = path.read_bytes()
    tokens = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+(\S+)\s", data)
    kind, w, h, scale = (
        tokens.group(1),
        int(tokens.group(2)),
        int(tokens.group(3)),
        float(tokens.group(4)),
    )
    c = 3 if kind == b"PF" else 1
    arr = np.frombuffer(data[tokens.end() :], dtype="<f4" if scale < 0 else ">f4", count=w * h * c)
    return np.flipud(arr.reshape(h, w) if c == 1 else arr.reshape(h, w, 3)).astype(np.float64)


def reference_metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Paper Table 1 metrics (the release's definitions), in float64 numpy."""
    ok = (gt > 0) & (gt < 1e10) & np.isfinite(gt) & (pred > 0) & (pred < 1e10)
    g, p = gt[ok], pred[ok]
    delta = (gt[(gt > 0) & (gt < 1e10)].max() - gt[(gt > 0) & (gt < 1e10)].min()) / 100
    e = np.log(g) - np.log(p)
    out = {
        "L1": np.mean(np.abs(g - p)),
        "L1_inv": np.mean(np.abs(1 / g - 1 / p)),
        "L1_rel": np.mean(np.abs(g - p) / g),
        "sc_inv": np.sqrt(max(np.mean(e**2) - np.mean(e) ** 2, 0)),
    }
    for k in (1, 3, 5, 10):
        out[f"inlier_{k}"] = 100 * np.mean(np.abs(g - p) / delta < k)
    return {k: float(v) for k, v in out.items()}


def _predict(ckpt, scene, out, *extra):
    assert (
        main(
            [
                "predict",
                "--checkpoint",
                str(ckpt),
                "--scene",
                str(scene),
                "--views",
                "2",
                "--out",
                str(out),
                "--no-progress",
                *extra,
            ]
        )
        == 0
    )


def _evaluate(ckpt, data, out, *extra) -> dict:
    assert (
        main(
            [
                "evaluate",
                "--checkpoint",
                str(ckpt),
                "--data",
                data,
                "--views",
                "2",
                "--out",
                str(out),
                "--no-progress",
                *extra,
            ]
        )
        == 0
    )
    return json.loads(Path(out).read_text())


def test_predict_writes_maps_at_input_size(checkpoint, mvsnet_scene, tmp_path):
    from PIL import Image

    _predict(checkpoint, mvsnet_scene, tmp_path)
    names = sorted(p.stem for p in (mvsnet_scene / "cams").glob("*_cam.txt"))
    names = [n[: -len("_cam")] if n.endswith("_cam") else n for n in names]
    assert sorted(p.stem for p in (tmp_path / "depth").glob("*.pfm")) == names
    for n in names:
        depth = read_pfm_numpy(tmp_path / "depth" / f"{n}.pfm")
        conf = read_pfm_numpy(tmp_path / "confidence" / f"{n}.pfm")
        assert depth.shape == conf.shape == (40, 56)
        assert np.isfinite(depth).all() and (depth > 0).mean() > 0.99
        assert ((conf >= 0) & (conf <= 1)).all()
        vis = Image.open(tmp_path / "vis" / f"{n}.png")
        assert vis.size == (56, 40) and vis.mode == "RGB"
    info = json.loads((tmp_path / "predictions.json").read_text())["predictions"]
    assert info[names[0]]["network_size"] == [32, 64] and len(info[names[0]]["sources"]) == 1


def test_the_configs_max_side_is_the_default_size_and_an_explicit_size_wins():
    """``config.max_side``: the image (here 96x128) is scaled to that longer side and rounded to
    multiples of 32; the prediction is the one at that explicit size, brought back to 96x128."""
    import dataclasses

    from atvsnet.pipelines.predict import predict_scene
    from mvsgeom.synthetic import synthetic_scene

    scene = synthetic_scene(
        3, views=2, height=96, width=128, natural_textures=0, num_objects=(1, 2)
    )
    torch.manual_seed(0)
    plain = ATVSNet(ATVSNetConfig.tiny()).eval()
    capped = ATVSNet(dataclasses.replace(plain.config, max_side=64)).eval()
    capped.load_state_dict(plain.state_dict())
    by_default = predict_scene(capped, scene, num_planes=8)
    explicit = predict_scene(
        plain, scene, num_planes=8, size=(64, 64)
    )  # 96x128 * 64/128 = 48x64 -> 64x64
    assert by_default.network_size == (64, 64) and predict_scene(
        plain, scene, num_planes=8
    ).network_size == (96, 128)
    assert by_default.depth.shape[-2:] == (96, 128) and torch.equal(
        by_default.depth, explicit.depth
    )
    assert predict_scene(capped, scene, num_planes=8, size=(32, 64)).network_size == (32, 64)
    for bad in (16, 64.0, True):
        with pytest.raises(ValueError, match="max_side"):
            ATVSNetConfig.tiny().__class__(
                **{**dataclasses.asdict(ATVSNetConfig.tiny()), "max_side": bad}
            )


def test_sources_follow_pair_txt(checkpoint, mvsnet_scene, tmp_path):
    from mvsgeom.io import read_pair

    _predict(checkpoint, mvsnet_scene, tmp_path)
    pairs = read_pair(mvsnet_scene / "pair.txt")
    info = json.loads((tmp_path / "predictions.json").read_text())["predictions"]
    for ref, lst in pairs.items():
        best = max(lst, key=lambda t: t[1])[0]
        assert info[f"{ref:08d}"]["sources"] == [f"{best:08d}"]


def _check_agreement(pred_dir: Path, gt_maps: dict[str, np.ndarray], result: dict) -> None:
    rows = {r["reference"]: r for r in result["per_image"]}
    assert set(rows) == set(gt_maps)
    means = {
        k: []
        for k in (
            "L1",
            "L1_inv",
            "L1_rel",
            "sc_inv",
            "inlier_1",
            "inlier_3",
            "inlier_5",
            "inlier_10",
        )
    }
    for name, gt in gt_maps.items():
        ref = reference_metrics(read_pfm_numpy(pred_dir / "depth" / f"{name}.pfm"), gt)
        for k, v in ref.items():
            assert rows[name][k] == pytest.approx(v, rel=2e-4, abs=1e-5), (name, k)
            means[k].append(v)
    for k, vs in means.items():
        assert result[k] == pytest.approx(float(np.mean(vs)), rel=2e-4, abs=1e-5), k


def test_evaluate_agrees_with_predict_pfms(checkpoint, mvsnet_scene, tmp_path):
    _predict(checkpoint, mvsnet_scene, tmp_path / "pred")
    result = _evaluate(checkpoint, f"mvsnet:{mvsnet_scene}", tmp_path / "eval.json")
    gt = {p.stem: read_pfm_numpy(p) for p in (mvsnet_scene / "depths").glob("*.pfm")}
    _check_agreement(tmp_path / "pred", gt, result)
    assert result["protocol"]["plane_protocol"] == "camera" and result["count"] == 3


@pytest.mark.skipif(not DEMON_PAIRS.is_dir(), reason=f"real data not found at {DEMON_PAIRS}")
@pytest.mark.parametrize("pair", ["mvs_test_00000", "sun3d_train_00000"])
def test_evaluate_agrees_with_predict_on_real_pairs(checkpoint, tmp_path, pair):
    """Real images and sensor depth with holes; the network runs at 96x128, compared at 480x640."""
    scene = DEMON_PAIRS / pair
    _predict(checkpoint, scene, tmp_path / "pred", "--planes", "demon_gt", "--size", "96x128")
    result = _evaluate(
        checkpoint,
        f"demon_pairs:{scene}",
        tmp_path / "eval.json",
        "--planes",
        "demon_gt",
        "--size",
        "96x128",
    )
    gt = {p.stem: np.load(p).astype(np.float64) for p in scene.glob("*.npy")}
    gt = {k: np.where(np.isfinite(v), v, 0.0) for k, v in gt.items()}
    _check_agreement(tmp_path / "pred", gt, result)
