"""The adaptive early exit on the torch actor: RL steps as the coprocessor runs an image with an early exit
(format 2; 3 with the rate readout), and the choice of (ε, m) from a sweep.

The rule is :class:`neuromorphic_coproc.network.EarlyExit`'s (the contract with the chip): an RL step that is
not an episode's first stops at the first time step t ≤ τ at which the decoded output u = tanh(mean) has
changed by less than ε (max over action dimensions, a fraction of the action half-range) for m consecutive
time steps; an episode's first RL step runs all T (the charge-up, as with a fixed cut-off). SLeaky carries
each row's membranes at its own exit step (:meth:`dock.train.snn.SpikingMLP.forward_early_exit` masks the rows
that have stopped), and resets at episode start.

:class:`EarlyExitPolicy` runs a batch of episodes in lockstep this way (the optimiser's sweep,
:mod:`dock.spttq.sweep`); :func:`choose_early_exit` picks (ε, m) among a sweep's early-exit rows: the fewest
time steps per episode among those whose mean return ≥ δ·r_b (r_b: the Leaky k = T row, the same threshold as
the τ rules of :mod:`dock.spttq.rules`), ties to fewer spikes, then SLeaky.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from dock.train.networks import SpikingActor
from dock.spttq.rules import SweepRow, baseline_row, return_threshold
from dock.train.snn import ExitRecord, NeuronKind
from neuromorphic_coproc.network import EarlyExit

#: the default (ε, m) grid of ``neurehab optimize --early-exit``: 3 × 3 points per neuron
DEFAULT_EPS_GRID: tuple[float, ...] = (0.01, 0.05, 0.2)
DEFAULT_M_GRID: tuple[int, ...] = (1, 2, 4)
#: never exits (ε = 0: no change is below it): how an episode's first RL step runs under the policy
_NO_EXIT = EarlyExit(eps=0.0, m=1)


def exit_grid(eps: Iterable[float] = DEFAULT_EPS_GRID, m: Iterable[int] = DEFAULT_M_GRID) -> list[EarlyExit]:
    """Every (ε, m) of the grid, ε-major; :class:`~neuromorphic_coproc.errors.SpecError` for a bad value."""
    return [EarlyExit(eps=e, m=k) for e in eps for k in m]


class EarlyExitPolicy:
    """A :class:`~dock.train.networks.SpikingActor` run RL step by RL step with an early exit, a batch at a time.

    Uses the actor's neuron and cut-off (:meth:`SpikingActor.set_neuron`; the cut-off τ bounds the exit).
    :meth:`reset` at episode start; :meth:`act` returns the deterministic actions and the
    :class:`~dock.train.snn.ExitRecord` (per-row time steps and spikes). With SLeaky the membranes are carried.
    """

    def __init__(self, actor: SpikingActor, rule: EarlyExit) -> None:
        self.actor = actor
        self.rule = rule
        self._first = True

    def reset(self) -> None:
        self.actor.reset_mem()
        self._first = True

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> tuple[torch.Tensor, ExitRecord]:
        actor = self.actor
        first = self._first
        self._first = False
        bound = actor.params.time_steps if first else actor.tau
        rule = _NO_EXIT if first else self.rule
        rec = actor.snn.forward_early_exit(actor.normalise(obs), bound, actor.dec_mean, rule)
        if actor.neuron is NeuronKind.SLEAKY:
            actor.snn.continue_()
        action = torch.tanh(actor.dec_mean(rec.last_spikes)) * actor.action_scale + actor.action_bias
        return action, rec


@dataclass(frozen=True)
class ExitChoice:
    """The chosen early-exit row, whether it beats the τ choice's row on time steps, and how it was chosen."""

    row: SweepRow
    threshold: float
    baseline_return: float
    fewer_time_steps_than_tau: bool | None

    @property
    def rule(self) -> EarlyExit:
        assert self.row.exit_eps is not None and self.row.exit_m is not None
        return EarlyExit(eps=self.row.exit_eps, m=self.row.exit_m)

    def as_dict(self) -> dict[str, Any]:
        return {"eps": self.row.exit_eps, "m": self.row.exit_m, "neuron": self.row.neuron.value,
                "tau": self.row.cutoff, "threshold": self.threshold, "baseline_return": self.baseline_return,
                "fewer_time_steps_than_tau": self.fewer_time_steps_than_tau, "chosen": self.row.as_dict()}


def exit_rows(rows: Sequence[SweepRow]) -> list[SweepRow]:
    return [r for r in rows if r.exit_m is not None]


def choose_early_exit(rows: Sequence[SweepRow], delta: float, tau_row: SweepRow | None = None) -> ExitChoice | None:
    """The early-exit row with the fewest time steps per episode whose mean return ≥ δ·r_b (module docstring);
    None when the sweep has no early-exit row or none meets the threshold."""
    base = baseline_row(rows)
    thr = return_threshold(base.mean_return, delta)
    ok = [r for r in exit_rows(rows) if r.mean_return >= thr]
    if not ok:
        return None
    row = min(ok, key=lambda r: (r.time_steps_per_episode, r.spikes_per_rl_step,
                                 0 if r.neuron is NeuronKind.SLEAKY else 1))
    fewer = None if tau_row is None else row.time_steps_per_episode < tau_row.time_steps_per_episode
    return ExitChoice(row=row, threshold=thr, baseline_return=base.mean_return, fewer_time_steps_than_tau=fewer)
