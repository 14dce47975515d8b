"""Issue 23, checkpoint family: every size a checkpoint declares is bounded before anything is
built or read (no hang, no allocator error), unknown entries are refused by name, and shipped
weights load by plain name only (paths go to load_checkpoint)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import torch

import atvsnet
from atvsnet.pipelines import checkpoint as ckpt_io
from atvsnet import weights
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet

CheckpointError = ckpt_io.CheckpointError


@pytest.fixture(scope="module")
def tiny_state():
    torch.manual_seed(0)
    return ATVSNet(ATVSNetConfig.tiny()).state_dict()


def _write(path: Path, *, config=None, model=None, **extra) -> Path:
    cfg = ckpt_io.config_to_dict(ATVSNetConfig.tiny())
    cfg.update(config or {})
    ckpt_io.save_atomic(
        {
            "format": ckpt_io.FORMAT,
            "config": cfg,
            "model": {} if model is None else model,
            "step": 0,
            **extra,
        },
        path,
    )
    return path


def _refused(path: Path, *needles: str, fn=ckpt_io.load_model, budget_s: float = 20.0) -> str:
    start = time.monotonic()
    with pytest.raises(CheckpointError) as e:
        fn(path)
    assert time.monotonic() - start < budget_s
    msg = str(e.value)
    assert str(path) in msg and all(n in msg for n in needles), msg
    return msg


# -- sizes bounded before building ----------------------------------------------------------------

CONFIGS = {
    "fem_units 200000": ({"fem_units": [3, 200000, 3, 3]}, "fem_units"),
    "fem_units 5 entries": ({"fem_units": [1, 1, 1, 1, 1]}, "fem_units"),
    "fem_units not a list": ({"fem_units": 3}, "bad model config"),
    "feature_channels 10**6": ({"feature_channels": 10**6}, "feature_channels must be <= 1024"),
    "fem_width 10**9": ({"fem_width": 10**9}, "fem_width"),
    "low_level_units 10**5": ({"low_level_units": 10**5}, "low_level_units must be <= 64"),
    "crm_channels 0": ({"crm_channels": 0}, "crm_channels must be a positive int"),
    "norm_groups bool": ({"norm_groups": True}, "norm_groups must be a positive int"),
    "spp_pools 10**5 entries": ({"spp_pools": [2] * 10**5}, "spp_pools"),
    "spp_pools huge pool": ({"spp_pools": [10**9]}, "spp_pools"),
    "spp_pools nested": ({"spp_pools": [[8]]}, "spp_pools"),
    "num_planes 10**9": ({"num_planes": 10**9}, "num_planes"),
    "num_planes float": ({"num_planes": 64.0}, "num_planes"),
    "max_side 10**9": ({"max_side": 10**9}, "max_side"),
    "hull_temperature inf": ({"hull_temperature": float("inf")}, "hull_temperature"),
    "hull_temperature text": ({"hull_temperature": "warm"}, "hull_temperature"),
    "aggregation_points nested": ({"aggregation_points": [["aam1"]]}, "bad model config"),
    "unknown config key": ({"layers": 10**9}, "unknown keys"),
}


@pytest.mark.parametrize("case", list(CONFIGS))
def test_config_sizes_are_bounded_before_building(tmp_path, case):
    change, needle = CONFIGS[case]
    _refused(_write(tmp_path / "c.pt", config=change), needle, budget_s=5.0)


def test_a_config_of_too_many_weights_is_refused_from_shapes_alone(tmp_path):
    """Every field within its bound, but 10^10 weights in all: refused before any is allocated."""
    path = _write(
        tmp_path / "wide.pt",
        config={"fem_width": 1024, "feature_channels": 1024, "fem_units": [64, 64, 64, 64]},
    )
    _refused(path, "weights, more than the 100,000,000", budget_s=10.0)


# -- declared sizes and unknown entries checked before reading -------------------------------------


def test_an_expanded_terabyte_extra_key_is_a_checkpoint_error(tmp_path, tiny_state):
    path = _write(
        tmp_path / "bomb.pt", model={**tiny_state, "extra": torch.zeros(1).expand(10**6, 10**6)}
    )
    _refused(path, "'extra'", "declares shape (1000000, 1000000)", fn=ckpt_io.load_checkpoint)


def test_an_expanded_weight_of_the_right_shape_is_refused(tmp_path, tiny_state):
    key = "features.fem.stem.0.0.weight"
    state = {**tiny_state, key: torch.zeros(1).expand(*tiny_state[key].shape)}
    _refused(_write(tmp_path / "e.pt", model=state), key, "expanded", fn=ckpt_io.load_checkpoint)


def test_an_expanded_tensor_outside_the_model_is_refused(tmp_path, tiny_state):
    path = _write(
        tmp_path / "o.pt",
        model=tiny_state,
        optimizer={"state": {0: {"square_avg": torch.zeros(1).expand(10**5, 10**5)}}},
    )
    _refused(path, "optimizer", "declares shape (100000, 100000)", fn=ckpt_io.load_checkpoint)


def test_an_unknown_model_key_is_named(tmp_path, tiny_state):
    path = _write(tmp_path / "u.pt", model={**tiny_state, "backdoor.weight": torch.zeros(3)})
    _refused(path, "backdoor.weight", "does not have", fn=ckpt_io.load_checkpoint)


def test_a_non_string_model_key_is_refused(tmp_path, tiny_state):
    path = _write(tmp_path / "i.pt", model={**tiny_state, 7: torch.zeros(3)})
    _refused(path, "does not have: 7", fn=ckpt_io.load_checkpoint)


def test_a_deeply_nested_entry_is_refused(tmp_path, tiny_state):
    deep = [torch.zeros(1)]
    for _ in range(60):
        deep = [deep]
    _refused(
        _write(tmp_path / "n.pt", model=tiny_state, note_data=deep),
        "nested deeper",
        fn=ckpt_io.load_checkpoint,
    )


def test_a_sparse_tensor_is_refused(tmp_path, tiny_state):
    sparse = torch.sparse_coo_tensor(torch.tensor([[0], [0]]), torch.tensor([1.0]), (10**6, 10**6))
    path = _write(tmp_path / "s.pt", model=tiny_state, extra=sparse)
    with pytest.raises(CheckpointError) as e:
        ckpt_io.load_checkpoint(path)
    assert str(path) in str(e.value)


def test_a_shared_storage_view_within_bounds_still_loads(tmp_path, tiny_state):
    """Slices of one storage (numel below the storage) are plain saved data, not a bomb."""
    base = torch.arange(10.0)
    path = _write(tmp_path / "v.pt", model=tiny_state, extra={"a": base[2:5], "b": base[::2]})
    ck = ckpt_io.load_checkpoint(path)
    assert ck["extra"]["a"].tolist() == [2.0, 3.0, 4.0] and ck["extra"]["b"].tolist() == [
        0,
        2,
        4,
        6,
        8,
    ]


def test_the_shipped_weights_and_a_training_checkpoint_still_load(tmp_path, tiny_state):
    for name in weights.available():
        assert ckpt_io.load_checkpoint(name)["model"]
    path = _write(
        tmp_path / "train.pt",
        model=tiny_state,
        optimizer={"state": {0: {"step": torch.tensor(3.0)}}},
        rng={"torch": torch.get_rng_state()},
    )
    model, _, _ = ckpt_io.load_model(path)
    assert isinstance(model, ATVSNet)


def test_evaluate_with_the_bomb_exits_2_with_one_line(tmp_path, tiny_state, capsys):
    from atvsnet.cli import main

    path = _write(
        tmp_path / "bomb.pt", model={**tiny_state, "extra": torch.zeros(1).expand(10**6, 10**6)}
    )
    assert main(["evaluate", "--checkpoint", str(path), "--count", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and "Traceback" not in err


# -- shipped weights by name only --------------------------------------------------------------------

PATHS = [
    "../../../../../elsewhere/x",
    "/an/absolute/path/x",
    "a/b",
    "..",
    ".",
    "",
    "weights\\tiny-synthetic",
    "tiny-synthetic/../tiny-synthetic",
    "nul\0byte",
]


@pytest.mark.parametrize("name", PATHS)
def test_load_pretrained_refuses_paths(name):
    with pytest.raises(CheckpointError, match=r"load_pretrained: .*load_checkpoint\(path\)"):
        atvsnet.load_pretrained(name)


def test_load_pretrained_refuses_a_path_object():
    with pytest.raises(CheckpointError, match="load_checkpoint"):
        atvsnet.load_pretrained(weights.path("tiny-synthetic"))


def test_load_pretrained_refuses_a_real_file_outside_the_shipped_weights(tmp_path, tiny_state):
    path = _write(tmp_path / "x.pt", model=tiny_state)
    rel = Path("../" * 12 + str(path.with_suffix(""))[1:])
    with pytest.raises(CheckpointError, match="which is a path"):
        atvsnet.load_pretrained(str(rel))
    model, _, _ = ckpt_io.load_model(path)  # what the message says to use instead
    assert isinstance(model, ATVSNet)


def test_load_pretrained_unknown_plain_name_lists_the_available():
    with pytest.raises(CheckpointError, match=r"no shipped weights named 'nope'; available: \["):
        atvsnet.load_pretrained("nope")


def test_load_pretrained_by_name_still_works():
    assert atvsnet.load_pretrained("tiny-synthetic").config.crm_channels == 4


@pytest.mark.parametrize(
    "label, make",
    [
        ("meta", lambda shape: torch.empty(shape, device="meta")),
        ("complex nan", lambda shape: torch.full(shape, complex(float("nan"), 0))),
        ("int64", lambda shape: torch.zeros(shape, dtype=torch.int64)),
        ("bool", lambda shape: torch.zeros(shape, dtype=torch.bool)),
        ("float16 inf", lambda shape: torch.full(shape, float("inf"), dtype=torch.float16)),
    ],
)
def test_a_weight_of_the_right_shape_but_no_real_data_is_refused(tmp_path, tiny_state, label, make):
    """A meta tensor (no data: was a RuntimeError), a complex NaN (was loaded as NaN weights), integer
    or bool weights (were cast silently) and a half-precision inf."""
    key = "features.fem.stem.0.0.weight"
    path = _write(tmp_path / "w.pt", model={**tiny_state, key: make(tiny_state[key].shape)})
    _refused(path, key, fn=ckpt_io.load_model)
