"""Spiking building blocks in torch: the Leaky (LIF) neuron, the Sequent Leaky neuron, spiking MLPs and OWS.

## Neuron (paper eqs. 1–3, as snnTorch 1.0 computes them)
For a layer with input current I[t] = W·X[t] + b, scalar decay β and threshold V_th::

    R[t]     = Θ(H[t−1] − V_th)                     (reset from the *stored* membrane, detached)
    H[t]     = clamp(β, 0, 1)·(1 − R[t])·H[t−1] + I[t]    (zero reset, leak, integrate)
    S[t]     = Θ(H[t] − V_th)                       (spike: strictly above threshold)

with H[0] = 0. This is snnTorch's ``Leaky(reset_mechanism="zero")`` with its default ``reset_delay=True``
(ARCHITECTURE.md, "Zero reset"): the reset lands one step after the spike, so trained weights mean what
they mean in snnTorch. Θ's gradient is the fast sigmoid surrogate ∂S/∂H = 1/(1 + k·|H − V_th|)², k = 10.
β (init 1.0) and V_th (init 2.0) are trainable per layer; β is clamped to [0, 1] where it is used.

## Sequent Leaky (SLeaky)
The same dynamics within a forward pass; between forward passes of one episode the membrane is carried
(``continue_``: detached, negatives cleared, H ← max(H, 0)) instead of reset, and reset only at episode
end (``reset_mem``) — the paper's Algorithm 2. The first RL step of an episode runs all T time steps,
later ones the SPTTQ cut-off τ.

## Encoding and decoding
Direct encoding: the observation is the input current source at every one of the T time steps, so the
first layer's current W₁·x + b₁ is computed once. OWS decoding (eq. 5): Ŷ = Σ_i W_i·S_i[K] + b over the
last hidden layer's spikes at the final time step K (one trainable linear map for the action mean and one
for the log-std).

## Speed
Layers run in multi-step mode: each layer's LIF recurrence runs over all K time steps, then the next
layer's linear map runs once over the stacked [K·B, N] spikes — one large matmul instead of K small ones.
The recurrence itself is a fused autograd function (:class:`_LIFSequence`) whose backward pass is
written out by hand, so autograd records one node per layer instead of ~6·K.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


class NeuronKind(enum.Enum):
    """Which spiking neuron an actor runs at inference: reset every RL step, or carried across steps."""

    LEAKY = "leaky"
    SLEAKY = "sleaky"


class FastSigmoidSpike(torch.autograd.Function):
    """Θ(x) forward, fast-sigmoid surrogate 1/(1 + k|x|)² backward (snnTorch's ``fast_sigmoid``)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, slope: float) -> torch.Tensor:
        ctx.save_for_backward(x)
        ctx.slope = slope
        return (x > 0).to(x.dtype)

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        (x,) = ctx.saved_tensors
        return grad / (ctx.slope * x.abs() + 1.0) ** 2, None


class _LIFSequence(torch.autograd.Function):
    """The LIF recurrence over K time steps with a hand-written BPTT backward.

    Inputs: current [K, B, N] (or [B, N], constant over time), β (scalar, unclamped), V_th (scalar),
    H[0] [B, N], slope k. Outputs: spikes S [K, B, N] and the final membrane H[K].
    Every operation works on one time step's [B, N] slab, which stays in cache, and on float32 0/1
    masks (the spike of step t is 1 minus the keep mask of step t+1). The backward pass follows the forward graph
    exactly (R detached, clamp's gradient zero outside [0, 1]).
    """

    @staticmethod
    def forward(ctx, current, beta, threshold, mem0, slope, constant_input):
        b = beta.clamp(0.0, 1.0)
        k_steps = constant_input if constant_input else current.shape[0]
        shape = (k_steps + 1,) + mem0.shape
        mems = current.new_empty(shape)
        # 1 − R as float32 0/1: float masks take the vectorised paths; bool ones run several times slower
        keep = current.new_empty(shape)
        mems[0] = mem0
        torch.le(mem0, threshold, out=keep[0])  # R for the first step, from the stored membrane
        spikes = current.new_empty((k_steps,) + mem0.shape)
        for t in range(k_steps):
            h = mems[t + 1]
            # H[t] = β·((1 − R)·H[t−1]) + I[t]: the same roundings as snnTorch, bit for bit
            torch.mul(mems[t], keep[t], out=h)
            h.mul_(b)
            h.add_(current if constant_input else current[t])
            torch.le(h, threshold, out=keep[t + 1])
            torch.sub(1.0, keep[t + 1], out=spikes[t])  # S[t] = Θ(H[t] − V_th)
        if any(ctx.needs_input_grad[:4]):
            ctx.save_for_backward(mems, keep, beta, threshold)
        ctx.slope = slope
        ctx.constant_input = bool(constant_input)
        return spikes, mems[k_steps].clone()

    @staticmethod
    def backward(ctx, grad_spikes, grad_mem_final):
        mems, keep, beta, threshold = ctx.saved_tensors
        k_steps = mems.shape[0] - 1
        b = beta.clamp(0.0, 1.0)
        slope = ctx.slope
        g_h = grad_mem_final.clone() if grad_mem_final is not None else torch.zeros_like(mems[0])
        g_cur = torch.zeros_like(mems[0]) if ctx.constant_input else torch.empty_like(mems[1:])
        g_b = mems.new_zeros(())
        g_th = mems.new_zeros(())
        tmp = torch.empty_like(mems[0])
        for t in range(k_steps - 1, -1, -1):
            # surrogate: ∂S/∂H = 1/(1 + k·|H − V_th|)²
            torch.sub(mems[t + 1], threshold, out=tmp)
            tmp.abs_().mul_(slope).add_(1.0).square_()
            torch.div(grad_spikes[t], tmp, out=tmp)
            g_th -= tmp.sum()
            g_h.add_(tmp)
            if ctx.constant_input:
                g_cur.add_(g_h)
            else:
                g_cur[t].copy_(g_h)
            torch.mul(mems[t], keep[t], out=tmp)  # (1 − R)·H[t−1]
            g_b += torch.dot(g_h.reshape(-1), tmp.reshape(-1))
            g_h.mul_(keep[t]).mul_(b)
        in_range = ((beta >= 0.0) & (beta <= 1.0)).to(g_b.dtype)
        return g_cur, g_b * in_range, g_th, g_h, None, None


def lif_sequence(
    current: torch.Tensor, beta: torch.Tensor, threshold: torch.Tensor, mem0: torch.Tensor, slope: float, steps: int | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the LIF recurrence: ``current`` is [K, B, N], or [B, N] held for ``steps`` steps (direct encoding)."""
    if steps is not None and steps < 1:
        raise ValueError(f"steps must be ≥ 1, got {steps}")
    constant = 0 if steps is None else int(steps)
    return _LIFSequence.apply(current, beta, threshold, mem0, slope, constant)


def lif_sequence_reference(current, beta, threshold, mem0, slope, steps=None):
    """The same recurrence written step by step with autograd — the spec :func:`lif_sequence` is tested against."""
    b = beta.clamp(0.0, 1.0)
    k_steps = steps if steps is not None else current.shape[0]
    mem, out = mem0, []
    for t in range(k_steps):
        reset = (mem - threshold > 0).to(mem.dtype).detach()
        mem = b * (1 - reset) * mem + (current if steps is not None else current[t])
        out.append(FastSigmoidSpike.apply(mem - threshold, slope))
    return torch.stack(out), mem


@dataclass(frozen=True)
class SpikingParams:
    """Neuron hyperparameters shared by every layer of a spiking network (paper, appendix table)."""

    time_steps: int = 16
    beta_init: float = 1.0
    threshold_init: float = 2.0
    surrogate_slope: float = 10.0
    learn_beta: bool = True
    learn_threshold: bool = True
    init_gain: float = 3.0


class Leaky(nn.Module):
    """One layer's LIF neurons (module docstring): trainable scalar β and V_th, zero reset, BPTT."""

    def __init__(self, params: SpikingParams) -> None:
        super().__init__()
        beta = torch.tensor(float(params.beta_init))
        thr = torch.tensor(float(params.threshold_init))
        self.beta = nn.Parameter(beta, requires_grad=params.learn_beta)
        self.threshold = nn.Parameter(thr, requires_grad=params.learn_threshold)
        self.slope = params.surrogate_slope

    def forward(self, current: torch.Tensor, mem0: torch.Tensor, steps: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Spikes [K, B, N] and final membrane for ``current`` [K, B, N] (or [B, N] for ``steps`` steps)."""
        return lif_sequence(current, self.beta, self.threshold, mem0, self.slope, steps)


class SLeaky(Leaky):
    """Sequent Leaky: Leaky dynamics whose membrane survives from one forward pass to the next.

    ``continue_(mem)`` is Algorithm 2's carry: the stored membrane becomes ``max(mem, 0)``, detached;
    ``reset_mem()`` clears it at episode end. ``initial(shape)`` is what the next pass starts from.
    """

    def __init__(self, params: SpikingParams) -> None:
        super().__init__(params)
        self._carried: torch.Tensor | None = None

    def initial(self, like: torch.Tensor) -> torch.Tensor:
        if self._carried is None or self._carried.shape != like.shape:
            return torch.zeros_like(like)
        return self._carried

    def continue_(self, mem: torch.Tensor) -> None:
        self._carried = mem.detach().clamp_min(0.0)

    def reset_mem(self) -> None:
        self._carried = None

    @property
    def carrying(self) -> bool:
        return self._carried is not None


@dataclass
class SpikeRecord:
    """What a spiking forward pass can report: per-layer spike counts per time step, summed over the batch."""

    counts: list[torch.Tensor]  # per layer: [K] spike counts
    last_spikes: torch.Tensor  # [K, B, N_last]: the last hidden layer's spikes at every time step

    @property
    def per_layer_total(self) -> list[float]:
        return [float(c.sum()) for c in self.counts]

    @property
    def per_step_total(self) -> torch.Tensor:
        return torch.stack(self.counts).sum(0)


class SpikingMLP(nn.Module):
    """Fully connected layers, each followed by Leaky (or SLeaky) neurons; direct-encoded input.

    ``forward(x, steps)`` returns the last layer's spikes at every time step [K, B, N_L] and, with
    ``record=True``, a :class:`SpikeRecord`. Membranes start at zero unless the neurons are SLeaky and
    carrying state (then from the carried state; call :meth:`continue_` after the pass to carry it on).
    """

    def __init__(self, in_dim: int, hidden: tuple[int, ...], params: SpikingParams, neuron: NeuronKind = NeuronKind.LEAKY) -> None:
        super().__init__()
        self.params = params
        dims = (in_dim,) + tuple(hidden)
        self.fcs = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        cls = SLeaky if neuron is NeuronKind.SLEAKY else Leaky
        self.lifs = nn.ModuleList(cls(params) for _ in hidden)
        with torch.no_grad():
            for fc in self.fcs:
                # PyTorch's default init leaves deep layers silent at V_th = 2 (ARCHITECTURE.md): scale it up.
                fc.weight.mul_(params.init_gain)
                fc.bias.mul_(params.init_gain)
        self._last_mems: list[torch.Tensor] = []
        # Spike × weight products in bfloat16 (exact 0/1 inputs, weights and currents rounded to bf16):
        # ~4× faster matmuls on CPUs with AMX/AVX-512 BF16. Training only; evaluation and export run float32.
        self.low_precision = False

    @property
    def out_dim(self) -> int:
        return self.fcs[-1].out_features

    def set_neuron(self, neuron: NeuronKind) -> None:
        """Swap every layer's neuron (same β and V_th): the optimiser's LIF → SLIF conversion."""
        cls = SLeaky if neuron is NeuronKind.SLEAKY else Leaky
        for i, old in enumerate(self.lifs):
            if type(old) is cls:
                continue
            new = cls(self.params)
            new.beta, new.threshold, new.slope = old.beta, old.threshold, old.slope
            self.lifs[i] = new

    def forward(self, x: torch.Tensor, steps: int | None = None, record: bool = False):
        k_steps = self.params.time_steps if steps is None else steps
        if not 1 <= k_steps:
            raise ValueError(f"steps must be ≥ 1, got {k_steps}")
        mems = []
        counts = []
        spikes = None
        for i, (fc, lif) in enumerate(zip(self.fcs, self.lifs)):
            if i == 0:
                current = fc(x)  # direct encoding: the same current at every time step
                mem0 = lif.initial(current) if isinstance(lif, SLeaky) else torch.zeros_like(current)
                spikes, mem = lif(current, mem0, steps=k_steps)
            else:
                k, b, n = spikes.shape
                flat = spikes.reshape(k * b, n)
                if self.low_precision:
                    current = F.linear(flat.to(torch.bfloat16), fc.weight.to(torch.bfloat16)).float() + fc.bias
                else:
                    current = fc(flat)
                current = current.reshape(k, b, -1)
                mem0 = lif.initial(current[0]) if isinstance(lif, SLeaky) else torch.zeros_like(current[0])
                spikes, mem = lif(current, mem0)
            mems.append(mem.detach())
            if record:
                counts.append(spikes.detach().sum(dim=(1, 2)))
        self._last_mems = mems
        if record:
            return spikes, SpikeRecord(counts=counts, last_spikes=spikes.detach())
        return spikes

    def continue_(self) -> None:
        """Carry the membranes of the last forward pass into the next one (SLeaky layers only)."""
        for lif, mem in zip(self.lifs, self._last_mems):
            if isinstance(lif, SLeaky):
                lif.continue_(mem)

    def reset_mem(self) -> None:
        for lif in self.lifs:
            if isinstance(lif, SLeaky):
                lif.reset_mem()

    @property
    def carrying(self) -> bool:
        return any(isinstance(l, SLeaky) and l.carrying for l in self.lifs)


def ows_fan_in_init(decoder: nn.Linear) -> None:
    """Initialise an OWS decoder small: it sums hundreds of 0/1 spikes, so default init gives large outputs."""
    bound = 1.0 / math.sqrt(decoder.in_features)
    nn.init.uniform_(decoder.weight, -bound, bound)
    nn.init.zeros_(decoder.bias)
