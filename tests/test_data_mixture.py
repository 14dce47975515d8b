"""Training on several sources at once: ``--data SPEC@W,...``, per-source reader options, and
pseudo-labelled scenes (``atvsnet.pipelines.data``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from atvsnet.pipelines.data import (
    PseudoLabelled,
    SceneDataset,
    mixture_choice,
    open_source,
    parse_mixture,
)
from atvsnet.pipelines.options import TrainOptions
from mvsgeom import with_plane_range
from mvsgeom.io import write_mvsnet
from mvsgeom.synthetic import synthetic_scene


def test_parse_mixture_weights_and_errors():
    assert parse_mixture("synthetic") == [("synthetic", 1.0)]
    assert parse_mixture("a@2, mvsnet:b?x=1@0.5") == [("a", 2.0), ("mvsnet:b?x=1", 0.5)]
    # numbers lists inside a source's options stay in it
    assert parse_mixture("h:D?frames=0:260@2,pseudo:m:T?bounds=-0.02,-0.03,.1,4@1,./x@3") == [
        ("h:D?frames=0:260", 2.0),
        ("pseudo:m:T?bounds=-0.02,-0.03,.1,4", 1.0),
        ("./x", 3.0),
    ]
    for bad in ("a@0", "a@-1", "a@inf", "a@x", "@1", "a,,b"):
        with pytest.raises(ValueError, match="--data"):
            parse_mixture(bad)


def test_mixture_choice_draws_sources_at_their_weights_and_repeats_them():
    weights = [1.0, 3.0]
    draws = np.array([mixture_choice(weights, 5, b) for b in range(4000)])
    assert abs(draws.mean() - 0.75) < 0.03  # share of source 1: 3 / 4
    assert [mixture_choice(weights, 5, b) for b in range(50)] == list(
        draws[:50]
    )  # a resumed run draws the same
    assert [mixture_choice(weights, 6, b) for b in range(50)] != list(draws[:50])
    assert {mixture_choice([2.0], 0, b) for b in range(20)} == {0}


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("scenes") / "s"
    write_mvsnet(root, synthetic_scene(1, views=3, height=64, width=96))
    return root


def test_reader_options_after_the_path_reach_that_source_only(scene_dir):
    plain = open_source(f"mvsnet:{scene_dir}", views=2)
    scaled = open_source(f"mvsnet:{scene_dir}?intrinsics_scale=2&intrinsics_rule=naive", views=2)
    assert torch.allclose(scaled[0].K[0, :2], plain[0].K[0, :2] * 2)  # parsed as a number, applied
    with pytest.raises(ValueError, match="key=value"):
        open_source(f"mvsnet:{scene_dir}?oops", views=2)


def test_pseudo_labels_are_classical_depth_cached_once(scene_dir, tmp_path):
    base = SceneDataset([scene_dir], num_views=2, plane_protocol=None)
    truth = SceneDataset([scene_dir], num_views=2, plane_protocol=None)[0].depth[0, 0]
    ds = PseudoLabelled(base, tmp_path / "cache", num_planes=32, scale=1.0)
    first = ds[0]
    label = first.depth[0, 0]
    kept = label > 0
    assert float(kept.float().mean()) > 0.3 and float(first.depth[1:].abs().sum()) == 0
    # in disparity, within one plane interval at the median (32 planes over the scene's camera range)
    d_min, d_max = with_plane_range(base[0], "camera").disparity_range[0].tolist()
    err = (1 / label - 1 / truth).abs()[kept & (truth > 0)]
    assert float(err.median()) < (d_max - d_min) / 31, (float(err.median()), (d_max - d_min) / 31)
    files = list((tmp_path / "cache").rglob("*.pfm"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns  # the cache is read back, not recomputed:
    assert torch.equal(ds[0].depth, first.depth) and files[0].stat().st_mtime_ns == stamp


def test_pseudo_labels_keep_only_confident_consistent_pixels(scene_dir, tmp_path):
    """min_confidence drops exactly the consistent pixels whose classical_mvs confidence is lower."""
    from mvsgeom import classical_mvs, planes_from_range

    base = SceneDataset([scene_dir], num_views=2, plane_protocol=None)
    loose = PseudoLabelled(base, tmp_path / "a", num_planes=32, scale=1.0, min_confidence=0.0)[0]
    strict = PseudoLabelled(base, tmp_path / "b", num_planes=32, scale=1.0, min_confidence=0.5)[0]
    ranged = with_plane_range(base[0], "camera")
    planes = planes_from_range(ranged.disparity_range[0].double(), 32)[0].float()
    _, conf = classical_mvs(
        ranged.images, ranged.K, ranged.cam_T_world, planes, scale=1.0, consistency=True
    )
    a, b = loose.depth[0, 0], strict.depth[0, 0]
    c = conf.reshape(a.shape)
    assert torch.equal(b > 0, (a > 0) & (c >= 0.5)) and torch.equal(b[b > 0], a[b > 0])
    assert 0 < int((b > 0).sum()) < int((a > 0).sum())
    with pytest.raises(ValueError, match="min_confidence"):
        PseudoLabelled(base, tmp_path / "c", min_confidence=1.0)


TEMPLE = Path(__file__).resolve().parents[2] / "shared" / "data" / "middlebury-templering"


@pytest.mark.skipif(
    not (TEMPLE / "templeR_par.txt").is_file(), reason="templeRing data not present"
)
def test_temple_pseudo_labels_lie_in_its_bounding_box(tmp_path):
    """Real photos without depth: the confident labels back-project into the published box."""
    box = (-0.023121, -0.038009, -0.09194, 0.078626, 0.121636, -0.017395)
    spec = f"middlebury_par:{TEMPLE}?bounds={','.join(map(str, box))}&turn_back=true"
    shares = {}
    for t in (0.0, 0.3):
        ds = PseudoLabelled(
            open_source(spec, views=2, shuffle=False),
            tmp_path / str(t),
            scale=0.25,
            min_confidence=t,
        )
        s = ds[0]
        z = s.depth[0, 0].double()
        ys, xs = torch.nonzero(z > 0, as_tuple=True)
        K, T = s.K[0].double(), s.cam_T_world[0].double()
        cam = torch.stack(
            [(xs - K[0, 2]) / K[0, 0] * z[ys, xs], (ys - K[1, 2]) / K[1, 1] * z[ys, xs], z[ys, xs]],
            1,
        )
        world = (cam - T[:3, 3]) @ T[:3, :3]  # R^T (x - t)
        inside = (
            (world > torch.tensor(box[:3]) - 3e-3) & (world < torch.tensor(box[3:]) + 3e-3)
        ).all(1)
        shares[t] = float(inside.double().mean())
    # measured 1.000 (0.3) vs 0.866 (0): the unfiltered labels include the black backdrop
    assert shares[0.3] >= 0.99 and shares[0.0] < shares[0.3] - 0.05, shares


def test_train_mixes_sources_and_pseudo_labels(scene_dir, tmp_path):
    """Two steps of a three-source mixture: finite losses, pseudo-labels cached in the run folder."""
    from atvsnet.pipelines.train import train

    out = tmp_path / "run"
    spec = f"synthetic@1,mvsnet:{scene_dir}@1,pseudo:mvsnet:{scene_dir}@2"
    opts = TrainOptions(
        config="tiny",
        data=spec,
        steps=6,
        batch_size=1,
        height=32,
        width=64,
        num_planes=8,
        loss="mixed",
        out=str(out),
        log_every=1,
        progress=False,
        synthetic={"natural_textures": 0.0},
    )
    summary = train(opts)
    assert summary["steps"] == 6
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert all(np.isfinite(x["loss"]) for x in lines)
    drawn = {mixture_choice([1, 1, 2], opts.seed, b) for b in range(6)}
    assert (2 in drawn) == bool(list((out / "pseudo-labels").rglob("*.pfm")))


def test_unknown_reader_option_of_a_source_is_refused(scene_dir):
    with pytest.raises(ValueError, match="unknown option"):
        TrainOptions(data=f"mvsnet:{scene_dir}@1,synthetic", read={"no_such_option": 1}, out="x")
