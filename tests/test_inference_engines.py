"""The inference engines `benchmarks/bench_predict.py` times beside PyTorch compute the same
network: ONNX Runtime (every graph optimisation on) and OpenVINO (fp32, where installed) each
match PyTorch fp32 within 1e-4 voxel of TSDF on the default (slim) 64³ generator, with the
coordinate term cached as at inference. A speed row for an engine that computed something else
would be meaningless."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_predict  # noqa: E402

TOLERANCE_VOX = 1e-4


@pytest.fixture(scope="module")
def slim_network():
    """The slim generator at 64³ with weights scaled up from their init (a trained network's
    outputs span the TSDF range; the init's sit near zero and would hide a mismatch), its
    inputs and its PyTorch fp32 output."""
    torch.manual_seed(0)
    module = bench_predict.PrimaryOutput(bench_predict.build(bench_predict.model_spec("slim")))
    with torch.no_grad():
        for parameter in module.parameters():
            parameter.mul_(3.0).add_(0.01 * torch.randn_like(parameter))
    inputs = (bench_predict.plank_input(1), bench_predict.conditions(1))
    with torch.inference_mode():
        reference = module(*inputs)
    assert float(reference.std()) > 0.1  # an output that varies, so the comparison can fail
    return module, inputs, reference


def test_onnx_runtime_matches_pytorch(slim_network):
    module, (occupancy, condition), reference = slim_network
    session, _, size = bench_predict.onnx_session(module, (occupancy, condition), threads=1)
    output = session.run(None, {"occupancy": occupancy.numpy(), "condition": condition.numpy()})[0]
    assert size > 1e6  # the weights travelled (2.7 M parameters)
    assert float((torch.from_numpy(output) - reference).abs().max()) <= TOLERANCE_VOX


@pytest.mark.parametrize("hint", ["LATENCY", "THROUGHPUT"])
def test_openvino_matches_pytorch(slim_network, hint):
    pytest.importorskip("openvino", reason='OpenVINO is the `engines` extra (make bench)')
    module, (occupancy, condition), reference = slim_network
    run = bench_predict.openvino_runner(module, (occupancy, condition), 1, hint)
    assert float((run(occupancy, condition) - reference).abs().max()) <= TOLERANCE_VOX
