"""int8 dynamic quantization of a model's Linear layers for CPU inference.

The CPU counterpart of the paper's AWQ: weights of every `nn.Linear` are stored as int8 with one
scale per output channel, activations are quantized on the fly per batch, and the matmuls run in
int8 (fbgemm / x86 kernels). Embeddings, convolutions and norms stay float32. The model must be
used for inference only afterwards (quantized layers carry no gradients).

torch 2.13 still ships `torch.ao.quantization.quantize_dynamic` (and its fbgemm/x86 kernels) but
marks it deprecated in favour of torchao's `quantize_`; torchao is not a dependency of this package,
so this module uses the in-tree API and is the one place to switch when torch drops it.
"""
from __future__ import annotations

import warnings

import torch
from torch import nn

QUANTIZE_MODES = ("int8",)


class QuantizeError(ValueError):
    """An unknown quantization mode or a model that cannot be quantized."""


def check_quantize_mode(mode: str | None) -> str | None:
    """Return `mode` if it is None or one of QUANTIZE_MODES, else raise QuantizeError."""
    if mode is not None and mode not in QUANTIZE_MODES:
        raise QuantizeError(f"unknown quantize mode {mode!r}; choose from {list(QUANTIZE_MODES)} or None")
    return mode


def quantize_model(model: nn.Module, mode: str = "int8") -> nn.Module:
    """Replace every nn.Linear of `model` (a CPU float model) in place by its int8 dynamic form; returns it."""
    check_quantize_mode(mode)
    devices = {p.device.type for p in model.parameters()}
    if devices != {"cpu"}:
        raise QuantizeError(f"int8 dynamic quantization runs on CPU; the model is on {sorted(devices)}")
    model.eval()
    with warnings.catch_warnings():
        # The deprecation notices of torch.ao (see the module docstring) say nothing actionable here.
        warnings.filterwarnings("ignore", message=r"torch\.ao\.quantization is deprecated")
        warnings.filterwarnings("ignore", message=r".*quantize_per_(tensor|channel).*deprecated")
        from torch.ao.quantization import per_channel_dynamic_qconfig, quantize_dynamic

        return quantize_dynamic(model, {nn.Linear: per_channel_dynamic_qconfig}, dtype=torch.qint8, inplace=True)

def count_quantized_linears(model: nn.Module) -> int:
    """Number of int8 dynamic Linear modules in `model`."""
    from torch.ao.nn.quantized.dynamic import Linear as DynamicLinear

    return sum(isinstance(m, DynamicLinear) for m in model.modules())
