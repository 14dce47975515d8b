"""atvsnet.pipelines.precision (detection, resolution, autocast) and atvsnet.pipelines.threads (defaults)."""

from __future__ import annotations

import pytest
import torch

import mvsgeom
from atvsnet.pipelines import precision as P
from atvsnet.pipelines import threads as T
from atvsnet.nn.config import ATVSNetConfig
from atvsnet.nn.model import ATVSNet


def test_cpuinfo_flags_are_read_not_assumed():
    text = "processor\t: 0\nflags\t\t: fpu sse avx512f amx_bf16 amx_tile\n\nprocessor\t: 1\nflags\t\t: fpu\n"
    assert "amx_bf16" in P._cpuinfo_flags(text) and "avx512_bf16" not in P._cpuinfo_flags(text)
    assert P._cpuinfo_flags("processor : 0\n") == set()


def test_cpu_detection_agrees_with_proc_cpuinfo():
    try:
        flags = P._cpuinfo_flags(open("/proc/cpuinfo").read())
    except OSError:
        pytest.skip("no /proc/cpuinfo on this system")
    assert P.cpu_has_native_bf16() == (
        "amx_bf16" in flags
    )  # AVX512-BF16 alone: fp32 (module docstring)


def test_resolve():
    assert P.resolve("fp32", "cpu") is None and P.resolve("bf16", "cpu") is torch.bfloat16
    assert P.resolve("auto", "cpu") is (torch.bfloat16 if P.cpu_has_native_bf16() else None)
    assert P.resolve("auto", "meta") is None
    with pytest.raises(ValueError, match="fp16 runs on CUDA only"):
        P.resolve("fp16", "cpu")
    with pytest.raises(ValueError, match="precision: expected one of"):
        P.resolve("half", "cpu")
    assert P.describe("fp32", "cpu") == "fp32" and P.describe("bf16", torch.device("cpu")) == "bf16"


def test_bf16_runs_the_convolutions_in_bf16_and_keeps_the_outputs_float32_and_close():
    """Under bf16 the 3-D convolutions run in bfloat16, while the soft-argmax, confidence and
    the aggregation's softmax stay float32; the disparity stays within the plane spacing."""
    torch.manual_seed(0)
    model = ATVSNet(ATVSNetConfig.tiny()).eval()
    B, V, H, W, D = 1, 3, 32, 64, 16
    K = torch.tensor([[50.0, 0, 31.5], [0, 50.0, 15.5], [0, 0, 1]]).expand(B, V, 3, 3)
    cam_T_world = torch.eye(4).repeat(B, V, 1, 1)
    cam_T_world[:, 1:, 0, 3] = torch.tensor([-0.1, 0.1])
    planes = mvsgeom.disparity_planes(0.1, 0.02, D).expand(B, -1)
    images = torch.rand(B, V, 3, H, W, generator=torch.Generator().manual_seed(1))
    seen = set()
    hook = model.regularization.register_forward_hook(lambda m, i, o: seen.add(o[0].dtype))
    with torch.no_grad():
        ref = model(images, K, cam_T_world, planes)
        with P.autocast("bf16", "cpu"):
            out = model(images, K, cam_T_world, planes)
    hook.remove()
    assert seen == {torch.float32, torch.bfloat16}
    assert out.disparity.dtype == torch.float32 and out.confidence.dtype == torch.float32
    assert (out.disparity - ref.disparity).abs().max() < 0.02  # one plane spacing
    with P.autocast("fp32", "cpu"):
        again = model(images, K, cam_T_world, planes)
    torch.testing.assert_close(again.disparity, ref.disparity)


def test_default_threads_divide_the_available_cores_among_workers():
    assert T.default_threads(cores=8, env={}) == 8
    assert T.default_threads(cores=8, env={"PYTEST_XDIST_WORKER_COUNT": "2"}) == 4
    assert T.default_threads(cores=8, env={"LOCAL_WORLD_SIZE": "3"}) == 2
    assert T.default_threads(cores=2, env={"PYTEST_XDIST_WORKER_COUNT": "4"}) == 1
    assert T.default_threads(cores=8, env={"OMP_NUM_THREADS": "1", "LOCAL_WORLD_SIZE": "2"}) == 1
    assert 1 <= T.default_threads() <= T.available_cores()
    with pytest.raises(ValueError, match="LOCAL_WORLD_SIZE"):
        T.default_threads(cores=2, env={"LOCAL_WORLD_SIZE": "x"})


def test_set_threads():
    before = torch.get_num_threads()
    try:
        assert T.set_threads(1) == 1 and torch.get_num_threads() == 1
        with pytest.raises(ValueError, match="threads"):
            T.set_threads(0)
    finally:
        torch.set_num_threads(before)
