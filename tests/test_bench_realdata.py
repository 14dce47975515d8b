"""benchmarks/bench_realdata.py: its protocol choice, and its rows agree with ``atvsnet evaluate``."""

from __future__ import annotations


import pytest
import torch

from atvsnet.pipelines.checkpoint import load_pretrained
from atvsnet.pipelines.evaluate import evaluate
from atvsnet.nn.model import ATVSNet
from conftest import load_benchmark
from atvsnet.pipelines.data import open_source


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("bench_realdata")


def test_protocol_is_never_gt_tight(bench):
    src = open_source(
        "synthetic:test",
        views=2,
        size=(32, 64),
        start=0,
        shuffle=False,
        synthetic_options={"natural_textures": 0.0},
    )
    scene = src.scene(0)
    assert (
        scene.disparity_range is not None
    )  # a synthetic scene's own range is the exact GT one ...
    assert bench.choose_protocol(scene, "auto") == "demon_gt"  # ... so it is not used
    assert (
        bench.choose_protocol(scene.replace(source="/data/x"), "auto") == "camera"
    )  # a file's range is
    assert (
        bench.choose_protocol(scene.replace(disparity_range=None, source="/data/x"), "auto")
        == "demon_gt"
    )
    with pytest.raises(SystemExit):
        bench.main(["--planes", "gt_minmax", "--sets", "synthetic", "--count", "1"])


def test_rows_equal_atvsnet_evaluate(bench):
    src = open_source(
        "synthetic:test",
        views=2,
        size=(64, 96),
        start=0,
        shuffle=False,
        synthetic_options={"natural_textures": 0.0},
    )
    samples = [src.scene(i) for i in range(2)]
    shipped = load_pretrained()
    torch.manual_seed(0)
    models = {"shipped": shipped, "untrained": ATVSNet(shipped.config).eval()}
    res = bench.evaluate_set(
        "s",
        samples,
        models,
        D=32,
        net_hw=(64, 96),
        planes="auto",
        methods=("shipped", "median", "classical+check"),
    )["methods"]
    for method, baseline in (("shipped", "model"), ("median", "median")):
        ref = evaluate(
            shipped,
            src,
            count=2,
            baseline=baseline,
            num_planes=32,
            size=(64, 96),
            protocol="demon_gt",
            progress=False,
        ).mean
        for k in ("L1", "L1_rel", "inlier_3"):
            assert res[method][k] == pytest.approx(ref[k], rel=1e-6), (method, k)
    assert res["shipped"]["density"] == 100.0 and 0 < res["classical+check"]["density"] < 100
