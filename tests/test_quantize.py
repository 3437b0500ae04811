"""int8 dynamic quantization: every Linear is replaced, decisions stay valid and close to fp32."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from aeroact_ros.actions import parse_action
from aeroact_ros.policy import AeroActPolicy, load_policy
from aeroact_ros.policy.decoding import action_candidates, candidate_logprobs
from aeroact_ros.policy.modeling import AeroActForCausalLM
from aeroact_ros.policy.quantize import QuantizeError, count_quantized_linears, quantize_model
from test_policy_hf import qwen_dir  # noqa: F401  (fixture: a tiny random Qwen2-VL checkpoint)
from tiny_model import random_frames, tiny_model

torch.set_num_threads(1)
INSTRUCTION = "climb above the grey stadium and stop over the park"


@pytest.fixture(scope="module")
def tiny():
    return tiny_model(INSTRUCTION, 5)


def frames(k: int) -> list[np.ndarray]:
    return random_frames(k, 48, 48)


def test_every_linear_is_quantized_and_scores_stay_close(tiny):
    model, proc = tiny
    # Exact nn.Linear only: torch never quantizes MultiheadAttention's out_proj (SigLIP's unused pooling head).
    n_linear = sum(type(m) is torch.nn.Linear for m in model.modules())
    quantized = quantize_model(copy.deepcopy(model))
    assert count_quantized_linears(quantized) == n_linear > 0
    assert not any(type(m) is torch.nn.Linear for m in quantized.modules())
    cands = action_candidates()
    ref = candidate_logprobs(model, proc, frames(4), INSTRUCTION, cands)
    got = candidate_logprobs(quantized, proc, frames(4), INSTRUCTION, cands)
    assert torch.isfinite(got).all()
    # int8 rounding moves sequence log-likelihoods a little, not arbitrarily.
    assert float((got - ref).abs().max()) < 0.05 * float(ref.abs().max())


def test_policy_option_and_errors(tiny, tmp_path):
    model, proc = tiny
    model.save_pretrained(tmp_path)
    proc.save_pretrained(tmp_path)
    policy = load_policy(str(tmp_path), quantize="int8")
    assert isinstance(policy, AeroActPolicy) and count_quantized_linears(policy.model) > 0
    assert parse_action(policy.decide(frames(8), INSTRUCTION))
    with pytest.raises(QuantizeError):
        AeroActPolicy(tmp_path, quantize="int4")
    with torch.device("meta"):
        off_cpu = AeroActForCausalLM(model.config)
    with pytest.raises(QuantizeError, match="CPU"):
        quantize_model(off_cpu)


def test_hf_backend_int8_option(qwen_dir):  # noqa: F811
    policy = load_policy(str(qwen_dir), constrained=True, quantize="int8")
    assert count_quantized_linears(policy.model) > 0
    assert policy.decide(frames(2), INSTRUCTION) in action_candidates()
