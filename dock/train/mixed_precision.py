"""bfloat16 matrix products for the ANN critics and actors, float32 everywhere else.

A product y = x·W runs with both operands in bfloat16 (8-bit mantissa, float32's exponent range) and its
result is widened back to float32 before the bias, the non-linearity and everything after it. The master
weights, their gradients, Adam's moments, the losses and the TD target stay float32; only the inputs of the
products are rounded. Backward runs its two products the same way: ∂L/∂x = g·Wᵀ and ∂L/∂W = xᵀ·g, with g and
x in bfloat16 and the results widened to float32 before they reach the optimiser.

Why a hand-written function rather than ``torch.autocast``: autocast casts every weight at every call (the
critic runs three times and the actor twice per update), which measured 1.4× on a 512-512-384 update here.
:class:`Bf16Weights` instead keeps one bfloat16 copy of each weight and re-casts it only when the weight
has changed: once per optimiser step (or Polyak update, or ``load_state_dict``), whatever the number of
forward calls in between. Two signals tell it: PyTorch's in-place version counter (``tensor._version``, which
``copy_`` and ``_foreach_lerp_`` bump) and an optimiser step hook (:func:`recast_after_step`), because fused
Adam updates the weights without bumping the counter.

Only the products between hidden layers run in bfloat16, where the FLOPs are: the first layer (a handful of
observation and action inputs, which bf16 would round to 3 significant digits) and the output layers (Q
values, μ and log σ) stay float32.

Only worth it where the CPU multiplies bfloat16 natively (Intel AMX or AVX-512-BF16, read from the CPU
flags: ``torch.backends.cpu.get_cpu_capability()`` says only "AVX512" on an AMX machine); elsewhere bfloat16
products are emulated and slower, so :func:`native_bf16_matmul` decides whether the config switch
``ann_matmul_bf16`` takes effect.
"""

from __future__ import annotations

import functools
import platform
from pathlib import Path

import torch

#: CPU flags (``/proc/cpuinfo``) that mean native bfloat16 matrix products.
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")


@functools.cache
def cpu_bf16_flags(cpuinfo: str = "/proc/cpuinfo") -> tuple[str, ...]:
    """The :data:`BF16_CPU_FLAGS` this CPU reports (empty off Linux or without them)."""
    if platform.system() != "Linux":
        return ()
    try:
        text = Path(cpuinfo).read_text(errors="replace")
    except OSError:
        return ()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            return tuple(f for f in BF16_CPU_FLAGS if f in flags)
    return ()


def native_bf16_matmul(device: torch.device | str) -> bool:
    """Whether bfloat16 products are native (and so faster) on ``device``: CPUs with AMX or AVX-512-BF16 only."""
    return torch.device(device).type == "cpu" and bool(cpu_bf16_flags())


class _Bf16MatMul(torch.autograd.Function):
    """y = (x in bf16) @ (W in bf16), widened to float32; backward's two products also in bf16."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, weight_lp: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        x_lp = x.to(torch.bfloat16)
        ctx.save_for_backward(x_lp, weight_lp)
        return torch.matmul(x_lp, weight_lp).float()

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        x_lp, weight_lp = ctx.saved_tensors
        g_lp = grad.to(torch.bfloat16)
        grad_x = torch.matmul(g_lp, weight_lp.transpose(-1, -2)).float() if ctx.needs_input_grad[0] else None
        grad_w = None
        if ctx.needs_input_grad[1]:
            grad_w = torch.matmul(x_lp.transpose(-1, -2), g_lp).float()
            if grad_w.dim() > weight_lp.dim():  # a 2-D weight applied to a batch of matrices
                grad_w = grad_w.sum(dim=tuple(range(grad_w.dim() - weight_lp.dim())))
        return grad_x, grad_w, None


class Bf16Weights:
    """bfloat16 copies of a module's weight matrices, re-cast only when a weight's version changes.

    ``matmul(x, w)`` computes x·w for a weight ``w`` laid out as the product wants it ([..., in, out]);
    ``linear(x, w)`` for an ``nn.Linear``-style weight [out, in]. Gradients flow to the float32 ``w``.
    """

    def __init__(self) -> None:
        self._cache: dict[int, tuple[int, torch.Tensor]] = {}
        self.casts = 0  # how many times a weight was cast (tests and benchmarks read it)

    def _low(self, weight: torch.Tensor, transpose: bool) -> torch.Tensor:
        key = id(weight) * 2 + int(transpose)
        version = weight._version
        hit = self._cache.get(key)
        if hit is not None and hit[0] == version and hit[1].device == weight.device:
            return hit[1]
        with torch.no_grad():
            src = weight.t() if transpose else weight
            low = src.to(torch.bfloat16).contiguous()
        self._cache[key] = (version, low)
        self.casts += 1
        return low

    def matmul(self, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        return _Bf16MatMul.apply(x, weight, self._low(weight, transpose=False))

    def linear(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
        y = _Bf16MatMul.apply(x, weight.t(), self._low(weight, transpose=True))
        return y if bias is None else y + bias

    def clear(self) -> None:
        self._cache.clear()


def recast_after_step(optimizer: torch.optim.Optimizer, *caches: Bf16Weights | None) -> None:
    """Drop the bf16 copies of ``caches`` after every ``optimizer.step()`` (fused Adam bumps no version)."""
    live = [c for c in caches if c is not None]
    if live:
        optimizer.register_step_post_hook(lambda *_: [c.clear() for c in live])
