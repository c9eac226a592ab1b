"""The chip profile's price of an inference, evaluated for a whole batch of inferences at once.

:meth:`neuromorphic_coproc.profiles.CostModel.estimate` prices one RL step from its counts (spikes and active
neuron updates per layer, time steps K, last-layer spikes at the final step). The model is affine in those
counts, so :class:`AffinePricing` reads its coefficients off ``estimate`` itself (one call at zero counts and
one per unit count) and checks them at a random point; a batch of inferences is then one matrix product. The
figures are the profile's, not a re-derivation of its formula.

Active updates. The profile counts an update as active when it leaves a non-zero membrane. In float32 a
membrane is zero only by coincidence (the layer's input current includes a trained bias), so a torch sweep
prices every update as active: A_l = K·n_l. Measured on the shipped KENV actor with the emulator: 100 % of
updates active in float32, 99.998 % in int8 (``--on int8`` uses the emulator's exact counts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from neuromorphic_coproc.profiles import CostModel

#: columns of a priced batch
LATENCY_US, ENERGY_UJ, SYNOPS = 0, 1, 2


class PricingError(RuntimeError):
    """The cost model is not affine in its counts (the profile module changed its model)."""


def _vec(estimate) -> np.ndarray:
    return np.array([estimate.latency_us, estimate.energy_uj, float(estimate.synops)], np.float64)


@dataclass(frozen=True)
class AffinePricing:
    """Latency (µs), energy (µJ) and synaptic operations of an inference as an affine map of its counts."""

    base: np.ndarray  # (3,)
    per_spike: np.ndarray  # (L, 3): one more spike in layer l, summed over the RL step's time steps
    per_active: np.ndarray  # (L, 3): one more active update in layer l
    per_step: np.ndarray  # (3,): one more time step
    per_output_spike: np.ndarray  # (3,): one more last-layer spike at the final time step (the OWS decoder reads it)
    sizes: tuple[int, ...]

    @classmethod
    def probe(cls, model: CostModel, sizes: tuple[int, ...]) -> AffinePricing:
        """Read the coefficients off ``model.estimate`` and check them at a non-trivial point."""
        n_layers = len(sizes)
        zeros = [0] * n_layers

        def unit(i: int) -> list[int]:
            return [1 if j == i else 0 for j in range(n_layers)]

        base = _vec(model.estimate(zeros, zeros, 0, 0))
        per_spike = np.stack([_vec(model.estimate(unit(i), zeros, 0, 0)) - base for i in range(n_layers)])
        per_active = np.stack([_vec(model.estimate(zeros, unit(i), 0, 0)) - base for i in range(n_layers)])
        per_step = _vec(model.estimate(zeros, zeros, 1, 0)) - base
        per_out = _vec(model.estimate(zeros, zeros, 0, 1)) - base
        pricing = cls(base, per_spike, per_active, per_step, per_out, tuple(sizes))
        spikes = [37 * (i + 3) for i in range(n_layers)]
        active = [11 * (i + 5) for i in range(n_layers)]
        want = _vec(model.estimate(spikes, active, 7, 13))
        got = pricing.price(np.asarray([spikes], np.float64), np.asarray([active], np.float64), 7, np.asarray([13.0]))[0]
        if not np.allclose(got, want, rtol=1e-9, atol=1e-12):
            raise PricingError(f"the chip profile's cost model is not affine in its counts: {got} != {want}")
        return pricing

    def price(self, spikes: np.ndarray, active: np.ndarray | None, time_steps: int | np.ndarray,
              output_spikes: np.ndarray) -> np.ndarray:
        """(n, 3) latency µs, energy µJ, synops for n inferences: ``spikes`` (n, L) per layer over the RL step,
        ``active`` (n, L) active updates (None: all, K·n_l), K (scalar or (n,)), ``output_spikes`` (n,)."""
        k = np.broadcast_to(np.asarray(time_steps, np.float64), (spikes.shape[0],))
        if active is None:
            active = k[:, None] * np.asarray(self.sizes, np.float64)[None, :]
        out = spikes @ self.per_spike + active @ self.per_active
        out += k[:, None] * self.per_step + np.asarray(output_spikes, np.float64)[:, None] * self.per_output_spike
        return out + self.base
