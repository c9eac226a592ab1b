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

With ``Readout.RATE`` (ours, :class:`neuromorphic_coproc.network.Readout`) the decoders read the last layer's
spike rate instead, r_L[t] = (1/t)·Σ_{t'≤t} S_L[t'], so one neuron firing once more moves the output by W_i/K
rather than W_i (:func:`readout_sequence`).

## Adaptive early exit (:meth:`SpikingMLP.forward_early_exit`)
Beyond the paper (its future work): an RL step's time steps stop once the decoded output has settled. The
rule is :class:`neuromorphic_coproc.network.EarlyExit`'s (the contract with the coprocessor): with
u[t] = tanh(decode(d[t])) (d[t] the decoders' input: S_L[t], or r_L[t] with the rate readout) and
c[t] = c[t−1] + 1 when max_a |u[t] − u[t−1]| < ε (else 0; c[1] = 0), a row
stops at the first t with c[t] ≥ m, else at the bound K. Rows of a batch stop at different time steps: a row
that has stopped is masked — its membranes and spikes freeze at its exit step while the others run on — so
its spike counts, final membranes (the SLeaky carry) and last-layer spikes are those of its own exit step.

## Speed
Layers run in multi-step mode: each layer's LIF recurrence runs over all K time steps, then the next
layer's linear map runs once over the stacked [K·B, N] spikes — one large matmul instead of K small ones.
The recurrence itself is a fused autograd function (:class:`_LIFSequence`) whose backward pass is
written out by hand, so autograd records one node per layer instead of ~6·K. On the CPU it runs as a
native kernel (:mod:`dock.train.lif_kernel`: each neuron's K steps in registers, one pass over memory each way,
bit-identical spikes and membranes), with the torch implementation as the fallback and on CUDA. With
``low_precision`` the hidden layers' spikes are produced directly in bfloat16 (0/1, exact), the spike
products stay bfloat16 until the kernel widens them and adds the bias, the kernel writes the current's
gradient in bfloat16 for the backward products, and the bfloat16 weight copies are made once per optimiser
step (:func:`track_spike_weights`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import torch
from torch import nn

from dock.train import lif_kernel
from dock.train.mixed_precision import Bf16Weights, recast_after_step
from neuromorphic_coproc.network import EarlyExit, Readout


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

    Inputs: current [K, B, N] (or [B, N] held for ``steps`` > 0 steps), β (scalar, unclamped), V_th (scalar),
    H[0] [B, N] (None: zeros), bias [N] (with a bfloat16 current only: I = float(current) + bias), slope k,
    the spikes' dtype and whether to keep what backward needs. Outputs: spikes S [K, B, N] and H[K].

    On CPU tensors the native kernel (:mod:`dock.train.lif_kernel`) runs both passes with each neuron's state in
    registers. Elsewhere (CUDA, or no C compiler) the torch path below does the same arithmetic with every
    operation on one time step's [B, N] slab, on float32 0/1 masks (the spike of step t is 1 minus the keep
    mask of step t+1). Both follow the forward graph exactly (R detached, clamp's gradient zero outside [0, 1])
    and give bit-identical spikes and membranes; their reductions (∂β, ∂V_th, ∂bias) differ by rounding only.
    """

    @staticmethod
    def forward(ctx, current, beta, threshold, mem0, bias, slope, steps, spike_dtype, save):
        constant = steps > 0
        k_steps = steps if constant else current.shape[0]
        b = beta.detach().clamp(0.0, 1.0)
        ctx.native = lif_kernel.applies(current, mem0, bias, beta, threshold)
        if ctx.native:
            spikes, mem_final, mems = lif_kernel.forward(current, bias, mem0, float(b), float(threshold.detach()),
                                                         k_steps, constant, save, spike_dtype)
            saved = (mems, beta, threshold)
        else:
            spikes, mem_final, mems, keep = _forward_torch(current, b, threshold.detach(), mem0, bias, k_steps,
                                                           constant, spike_dtype)
            saved = (mems, keep, beta, threshold)
        if save:
            ctx.save_for_backward(*saved)
        ctx.slope = slope
        ctx.constant = constant
        ctx.current_dtype = current.dtype
        ctx.set_materialize_grads(False)
        return spikes, mem_final

    @staticmethod
    def backward(ctx, grad_spikes, grad_mem_final):
        needs = ctx.needs_input_grad
        if ctx.native:
            mems, beta, threshold = ctx.saved_tensors
            if grad_spikes is None:
                grad_spikes = mems.new_zeros(mems[1:].shape)
            elif grad_spikes.dtype not in (torch.float32, torch.bfloat16):  # the kernel reads these two only
                grad_spikes = grad_spikes.float()
            b = float(beta.detach().clamp(0.0, 1.0))
            g_cur, g_bias, g_mem0, g_b, g_th = lif_kernel.backward(
                mems, grad_spikes.contiguous(), None if grad_mem_final is None else grad_mem_final.float().contiguous(),
                b, float(threshold.detach()), ctx.slope, ctx.constant, ctx.current_dtype, needs[4], needs[3])
            g_b = torch.full_like(beta, g_b if 0.0 <= float(beta.detach()) <= 1.0 else 0.0)
            g_th = torch.full_like(threshold, g_th)
        else:
            mems, keep, beta, threshold = ctx.saved_tensors
            g_cur, g_bias, g_mem0, g_b, g_th = _backward_torch(mems, keep, beta, threshold, grad_spikes, grad_mem_final,
                                                               ctx.slope, ctx.constant, ctx.current_dtype, needs[4])
        return g_cur, g_b, g_th, g_mem0 if needs[3] else None, g_bias if needs[4] else None, None, None, None, None


def _forward_torch(current, b, threshold, mem0, bias, k_steps, constant, spike_dtype):
    """The recurrence in torch operations (see :class:`_LIFSequence`): (spikes, H[K], H[0..K], keep masks)."""
    if bias is not None:
        current = current.float() + bias  # a bfloat16 product, widened, then the bias: as F.linear's order would
    shape = tuple(current.shape) if constant else tuple(current.shape[1:])
    f32 = dict(dtype=torch.float32, device=current.device)
    mems = torch.empty((k_steps + 1,) + shape, **f32)
    # 1 − R as float32 0/1: float masks take the vectorised paths; bool ones run several times slower
    keep = torch.empty((k_steps + 1,) + shape, **f32)
    if mem0 is None:
        mems[0].zero_()
    else:
        mems[0] = mem0
    torch.le(mems[0], threshold, out=keep[0])  # R for the first step, from the stored membrane
    spikes = torch.empty((k_steps,) + shape, **f32)
    for t in range(k_steps):
        h = mems[t + 1]
        # H[t] = β·((1 − R)·H[t−1]) + I[t]: the same roundings as snnTorch, bit for bit
        torch.mul(mems[t], keep[t], out=h)
        h.mul_(b)
        h.add_(current if constant else current[t])
        torch.le(h, threshold, out=keep[t + 1])
        torch.sub(1.0, keep[t + 1], out=spikes[t])  # S[t] = Θ(H[t] − V_th)
    return spikes.to(spike_dtype), mems[k_steps].clone(), mems, keep


def _backward_torch(mems, keep, beta, threshold, grad_spikes, grad_mem_final, slope, constant, current_dtype,
                    want_bias):
    """BPTT through :func:`_forward_torch`: (∂current, ∂bias or None, ∂H[0], ∂β, ∂V_th)."""
    k_steps = mems.shape[0] - 1
    b = beta.clamp(0.0, 1.0)
    g_h = grad_mem_final.float().clone() if grad_mem_final is not None else torch.zeros_like(mems[0])
    g_cur = torch.zeros_like(mems[0]) if constant else torch.empty_like(mems[1:])
    g_b = mems.new_zeros(())
    g_th = mems.new_zeros(())
    tmp = torch.empty_like(mems[0])
    for t in range(k_steps - 1, -1, -1):
        if grad_spikes is not None:
            # surrogate: ∂S/∂H = 1/(1 + k·|H − V_th|)²
            torch.sub(mems[t + 1], threshold, out=tmp)
            tmp.abs_().mul_(slope).add_(1.0).square_()
            torch.div(grad_spikes[t].float(), tmp, out=tmp)
            g_th -= tmp.sum()
            g_h.add_(tmp)
        if constant:
            g_cur.add_(g_h)
        else:
            g_cur[t].copy_(g_h)
        torch.mul(mems[t], keep[t], out=tmp)  # (1 − R)·H[t−1]
        g_b += torch.dot(g_h.reshape(-1), tmp.reshape(-1))
        g_h.mul_(keep[t]).mul_(b)
    in_range = ((beta >= 0.0) & (beta <= 1.0)).to(g_b.dtype)
    g_bias = g_cur.sum(dim=tuple(range(g_cur.dim() - 1))) if want_bias and not constant else None
    return g_cur.to(current_dtype), g_bias, g_h, (g_b * in_range).reshape(beta.shape), g_th.reshape(threshold.shape)


def lif_sequence(
    current: torch.Tensor, beta: torch.Tensor, threshold: torch.Tensor, mem0: torch.Tensor | None, slope: float,
    steps: int | None = None, bias: torch.Tensor | None = None, spike_dtype: torch.dtype = torch.float32,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the LIF recurrence: ``current`` is [K, B, N], or [B, N] held for ``steps`` steps (direct encoding).

    ``mem0`` None starts from zero. A bfloat16 ``current`` (a spike product) comes with its float32 ``bias``:
    I = float(current) + bias. Spikes come out in ``spike_dtype`` (0/1 is exact in bfloat16).
    """
    if steps is not None and steps < 1:
        raise ValueError(f"steps must be ≥ 1, got {steps}")
    if (bias is not None) != (current.dtype == torch.bfloat16):
        raise ValueError(f"a bias goes with a bfloat16 current only (current {current.dtype}, bias {bias is not None})")
    inputs = (current, beta, threshold, mem0, bias)
    save = torch.is_grad_enabled() and any(t is not None and t.requires_grad for t in inputs)
    constant = 0 if steps is None else int(steps)
    return _LIFSequence.apply(current, beta, threshold, mem0, bias, slope, constant, spike_dtype, save)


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


def readout_sequence(spikes: torch.Tensor, readout: Readout) -> torch.Tensor:
    """The decoders' input at every time step from the last layer's spikes [K, B, N]: the spikes themselves
    (``LAST``) or their running mean r[t] = (1/t)·Σ_{t'≤t} S[t'] (``RATE``). Differentiable; [K, B, N]."""
    if readout is Readout.LAST:
        return spikes
    steps = torch.arange(1, spikes.shape[0] + 1, dtype=torch.float32, device=spikes.device)
    return spikes.float().cumsum(0) / steps.view(-1, *([1] * (spikes.dim() - 1)))


def readout_final(spikes: torch.Tensor, readout: Readout) -> torch.Tensor:
    """The decoders' input at the final time step K, [B, N]: S[K] (``LAST``) or the mean over the K steps."""
    return spikes[-1] if readout is Readout.LAST else spikes.float().mean(0)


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
    readout: Readout = Readout.LAST  #: what the decoders read (:func:`readout_sequence`)

    def __post_init__(self) -> None:
        # a run's config may hold the readout's name: make it the enum once, so every ``is`` test below holds
        object.__setattr__(self, "readout", Readout(self.readout))


class Leaky(nn.Module):
    """One layer's LIF neurons (module docstring): trainable scalar β and V_th, zero reset, BPTT."""

    def __init__(self, params: SpikingParams) -> None:
        super().__init__()
        beta = torch.tensor(float(params.beta_init))
        thr = torch.tensor(float(params.threshold_init))
        self.beta = nn.Parameter(beta, requires_grad=params.learn_beta)
        self.threshold = nn.Parameter(thr, requires_grad=params.learn_threshold)
        self.slope = params.surrogate_slope

    def forward(self, current: torch.Tensor, mem0: torch.Tensor | None, steps: int | None = None,
                bias: torch.Tensor | None = None,
                spike_dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
        """Spikes [K, B, N] and final membrane for ``current`` [K, B, N] (or [B, N] for ``steps`` steps);
        ``mem0`` None starts from zero; ``bias`` and ``spike_dtype`` as in :func:`lif_sequence`."""
        return lif_sequence(current, self.beta, self.threshold, mem0, self.slope, steps, bias, spike_dtype)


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
    last_spikes: torch.Tensor  # [K, B, N_last]: the decoders' input at every time step (readout_sequence)

    @property
    def per_layer_total(self) -> list[float]:
        return [float(c.sum()) for c in self.counts]


@dataclass
class ExitRecord:
    """What :meth:`SpikingMLP.forward_early_exit` ran, per batch row (B rows, L layers, bound K time steps)."""

    steps: torch.Tensor  # [B] int64: time steps each row ran (1..K)
    spikes: torch.Tensor  # [B, L] float32: spikes per layer over the row's time steps
    per_time: torch.Tensor  # [K, L] float32: spikes at each time step, summed over the rows still running
    decoder_spikes: torch.Tensor  # [B] float32: last-layer spikes over all time steps run (the decoder reads each)
    last_spikes: torch.Tensor  # [B, N_L]: the decoders' input at each row's exit step (readout_sequence)
    outputs: torch.Tensor  # [K, B, A]: u[t] = tanh(decode(d[t])) (readout_sequence), frozen after a row's exit step

    @property
    def per_layer_total(self) -> list[float]:
        return [float(c) for c in self.spikes.sum(dim=0)]


class _SpikeWeights(Bf16Weights):
    """The bfloat16 copies of a SpikingMLP's hidden weights, in ``nn.Linear``'s [out, in] layout."""

    def low(self, weight: torch.Tensor) -> torch.Tensor:
        return self._low(weight, transpose=False)


class _SpikeProduct(torch.autograd.Function):
    """c = S·Wᵀ for 0/1 spikes S [M, in] and W [out, in], both in bfloat16; c stays bfloat16 [M, out].

    The layer's LIF kernel widens c and adds the bias, so no float32 copy of the product is made. Backward:
    ∂L/∂S = g·W in bfloat16 (the spikes' dtype) and ∂L/∂W = gᵀ·S rounded to bfloat16, widened to float32 —
    the same products and roundings as ``F.linear`` on bfloat16 operands with an autograd cast around it.
    """

    @staticmethod
    def forward(ctx, spikes: torch.Tensor, weight: torch.Tensor,  # type: ignore[override]
                weight_lp: torch.Tensor) -> torch.Tensor:
        s = spikes.to(torch.bfloat16)
        ctx.save_for_backward(s, weight_lp)
        return torch.mm(s, weight_lp.t())

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        s, w = ctx.saved_tensors
        g = grad.to(torch.bfloat16)
        grad_s = torch.mm(g, w) if ctx.needs_input_grad[0] else None
        grad_w = torch.mm(g.t(), s).float() if ctx.needs_input_grad[1] else None
        return grad_s, grad_w, None


class SpikingMLP(nn.Module):
    """Fully connected layers, each followed by Leaky (or SLeaky) neurons; direct-encoded input.

    ``forward(x, steps)`` returns the last layer's spikes at every time step [K, B, N_L] and, with
    ``record=True``, a :class:`SpikeRecord`. Membranes start at zero unless the neurons are SLeaky and
    carrying state (then from the carried state; call :meth:`continue_` after the pass to carry it on).

    With ``low_precision`` (training on CPUs with bfloat16 products) the hidden-to-hidden products run in
    bfloat16: spikes (exact) and weights rounded to bfloat16, the product rounded to bfloat16 and then widened
    and biased in float32. The hidden layers' spikes are then bfloat16 tensors (the last layer's stay float32).
    The weights are cast once per optimiser step where :func:`track_spike_weights` registered the optimiser,
    else once per forward pass.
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
        self._bf16 = _SpikeWeights()
        self._bf16_tracked = False  # set by track_spike_weights: an optimiser hook clears the copies after each step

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
        low = self.low_precision
        if low and not self._bf16_tracked:
            self._bf16.clear()  # no optimiser hook says when the weights change: cast them afresh each pass
        mems = []
        counts = []
        spikes = None
        last = len(self.fcs) - 1
        for i, (fc, lif) in enumerate(zip(self.fcs, self.lifs)):
            # a hidden layer's spikes feed only the next bf16 product: emit them in bf16 (0/1, exact)
            spike_dtype = torch.bfloat16 if low and i < last else torch.float32
            if i == 0:
                current = fc(x)  # direct encoding: the same current at every time step
                mem0 = lif.initial(current) if isinstance(lif, SLeaky) else None
                spikes, mem = lif(current, mem0, steps=k_steps, spike_dtype=spike_dtype)
            else:
                k, b, n = spikes.shape
                flat = spikes.reshape(k * b, n)
                bias = None
                if low:
                    current, bias = _SpikeProduct.apply(flat, fc.weight, self._bf16.low(fc.weight)), fc.bias
                else:
                    current = fc(flat)
                current = current.reshape(k, b, -1)
                mem0 = lif.initial(current[0].float()) if isinstance(lif, SLeaky) else None
                spikes, mem = lif(current, mem0, bias=bias, spike_dtype=spike_dtype)
            mems.append(mem.detach())
            if record:
                counts.append(spikes.detach().sum(dim=(1, 2), dtype=torch.float32))
        self._last_mems = mems
        if record:
            return spikes, SpikeRecord(counts=counts, last_spikes=readout_sequence(spikes.detach(), self.params.readout))
        return spikes

    @torch.no_grad()
    def forward_early_exit(self, x: torch.Tensor, max_steps: int, decode, rule: EarlyExit) -> ExitRecord:
        """Run at most ``max_steps`` time steps, each row stopping by ``rule`` (module docstring, early exit).

        ``x`` [B, in] (normalised observations), ``decode`` maps the decoders' input [..., N_L] (the last layer's
        spikes or their running rate, :func:`readout_sequence`) to the decoded output [..., A] before the tanh (the actor's OWS mean decoder). After the pass :meth:`continue_`
        carries each row's membranes at its own exit step. Inference only (no autograd, float32 products).

        How: every layer runs the bound's K time steps for every row in multi-step mode (as :meth:`forward`),
        then u[t] is decoded at every time step, each row's exit step e is found, and the row is masked from
        e on — its spike counts stop at e, its last-layer spikes and membranes are those of e. No layer takes
        anything from a later time step or a later layer, so this is exactly a row whose state and spikes
        froze at e (the coprocessor emulator does the same); it computes up to K steps for every row, which
        on a CPU is cheaper than K·L single-step passes.
        """
        if max_steps < 1:
            raise ValueError(f"max_steps must be ≥ 1, got {max_steps}")
        k_steps = max_steps
        b = x.shape[0]
        layer_spikes: list[torch.Tensor] = []  # per layer [K, B, N]
        layer_mems: list[torch.Tensor] = []  # per layer: H[0..K] [K+1, B, N] (SLeaky: the carry's source)
        spikes = None
        for i, (fc, lif) in enumerate(zip(self.fcs, self.lifs)):
            if i == 0:
                current, constant = fc(x).contiguous(), True  # direct encoding: one current held K steps
            else:
                k, bb, n = spikes.shape
                current, constant = fc(spikes.reshape(k * bb, n)).reshape(k, bb, -1).contiguous(), False
            n_out = fc.out_features
            mem0 = lif.initial(x.new_zeros(b, n_out)).contiguous() if isinstance(lif, SLeaky) else None
            beta = lif.beta.detach().clamp(0.0, 1.0)
            thr = lif.threshold.detach()
            if lif_kernel.applies(current, mem0):
                spikes, _, mems = lif_kernel.forward(current, None, mem0, float(beta), float(thr), k_steps, constant,
                                                     True, torch.float32)
            else:
                spikes, _, mems, _ = _forward_torch(current, beta, thr, mem0, None, k_steps, bool(constant), torch.float32)
            layer_spikes.append(spikes)
            layer_mems.append(mems)
        dec_in = readout_sequence(spikes, self.params.readout)  # the decoders' input at every t
        u = torch.tanh(decode(dec_in))  # [K, B, A]
        eps = torch.tensor(rule.eps, dtype=torch.float32)  # compared in float32, as the coprocessor does
        exit_at = torch.full((b,), k_steps, dtype=torch.int64)  # e per row (1-based)
        stopped = torch.zeros(b, dtype=torch.bool)
        calm = torch.zeros(b, dtype=torch.int64)  # c[t]: consecutive time steps with a change below ε
        for t in range(1, k_steps):
            small = (u[t] - u[t - 1]).abs().amax(dim=1) < eps
            calm = torch.where(small, calm + 1, torch.zeros_like(calm))
            hit = (calm >= rule.m) & ~stopped
            exit_at = torch.where(hit, torch.full_like(exit_at, t + 1), exit_at)
            stopped |= hit
        ran = (torch.arange(k_steps)[:, None] < exit_at[None, :]).to(torch.float32)  # [K, B]: time step t ran
        counts = torch.stack([(s.sum(dim=2) * ran) for s in layer_spikes], dim=2)  # [K, B, L]
        rows = torch.arange(b)
        last = dec_in[exit_at - 1, rows]
        frozen = u[(torch.minimum(torch.arange(k_steps)[:, None], exit_at[None, :] - 1)), rows[None, :]]
        self._last_mems = [m[exit_at, rows] for m in layer_mems]  # each row's H[e]
        return ExitRecord(steps=exit_at, spikes=counts.sum(dim=0), per_time=counts.sum(dim=1),
                          decoder_spikes=counts[:, :, -1].sum(dim=0), last_spikes=last, outputs=frozen)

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


def track_spike_weights(net: nn.Module, optimizer: torch.optim.Optimizer) -> None:
    """Let ``optimizer``'s steps invalidate the bfloat16 weight copies of every :class:`SpikingMLP` in ``net``.

    Without it a low-precision SpikingMLP casts its weights at every forward pass (always right); with it,
    once per optimiser step, however many passes run in between. Needed because a fused Adam step changes the
    weights without bumping their version counters; changes that do bump them (``copy_``, Polyak's lerp,
    ``load_state_dict``) are caught by the cache itself (:class:`dock.train.mixed_precision.Bf16Weights`).
    Call it for the optimiser that owns the network's parameters.
    """
    for m in net.modules():
        if isinstance(m, SpikingMLP):
            recast_after_step(optimizer, m._bf16)
            m._bf16_tracked = True


def ows_fan_in_init(decoder: nn.Linear) -> None:
    """Initialise an OWS decoder small: it sums hundreds of 0/1 spikes, so default init gives large outputs."""
    bound = 1.0 / math.sqrt(decoder.in_features)
    nn.init.uniform_(decoder.weight, -bound, bound)
    nn.init.zeros_(decoder.bias)
