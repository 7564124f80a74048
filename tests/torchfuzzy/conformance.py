"""The one conformance check every `Function` must pass (after gpytorch's base kernel test case)."""

from __future__ import annotations

import copy
import io

import torch
from torch.autograd import gradcheck

from torchfuzzy import Function


def check_function(make, x: torch.Tensor, differentiable: bool = True) -> None:
    """``make(dtype)`` builds a ready (fitted) module; ``x`` is ``(N, in_features)`` float64."""
    module = make(torch.float64)
    assert isinstance(module, Function)
    n, d = x.shape
    assert d == module.in_features

    # shape, any leading dimensions, a 1-D input is one sample
    y = module(x)
    assert y.shape == (n, module.out_features)
    assert torch.isfinite(y).all()
    assert module(x.reshape(2, n // 2, d)).shape == (2, n // 2, module.out_features)
    assert module(x[0]).shape == (module.out_features,)

    # batched == per-sample loop
    per_sample = torch.stack([module(xi) for xi in x])
    torch.testing.assert_close(y, per_sample, rtol=1e-10, atol=1e-12)

    # float32 and float64 agree
    module32 = copy.deepcopy(module).to(torch.float32)
    assert module32(x.float()).dtype == torch.float32
    torch.testing.assert_close(module32(x.float()).double(), y, rtol=1e-3, atol=1e-4)

    # gradient with respect to the input and the parameters
    if differentiable:
        xg = x[:4].clone().requires_grad_(True)
        assert gradcheck(lambda t: module(t), (xg,), eps=1e-6, atol=1e-5)
        params = [p for p in module.parameters() if p.requires_grad]
        if params:
            module(x).square().sum().backward()
            assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in params)

    # state_dict round-trip into a fresh module of the same configuration
    buffer = io.BytesIO()
    torch.save(module.state_dict(), buffer)
    buffer.seek(0)
    fresh = make(torch.float64)
    with torch.no_grad():
        for p in fresh.parameters():
            p.add_(0.5)  # make sure the load really overwrites
    fresh.load_state_dict(torch.load(buffer))
    torch.testing.assert_close(fresh(x), y, rtol=0, atol=0)

    # .to() moves and converts; the module then refuses input of the old dtype clearly
    moved = copy.deepcopy(module).to(device="cpu", dtype=torch.float32)
    assert moved.dtype == torch.float32
    try:
        moved(x)
    except TypeError as err:
        assert "dtype" in str(err)
    else:
        raise AssertionError("a float32 module accepted float64 input silently")
