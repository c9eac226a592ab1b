"""Training configuration: one frozen dataclass, loaded from the YAML files shipped in ``dock/configs``.

``paper`` is the appendix table unchanged (meant for ``--device cuda``); ``cpu`` trains KENV and DENV on a
2-core machine (HSAC: about 10 minutes of a core for 30k steps; SSAC about 45); ``paper-cpu`` is the paper's
network (512-512-384) with a 10k-step budget a 2-core machine trains in about an hour; ``smoke`` runs in
seconds, for tests. Unknown keys and
out-of-range values are errors that name the key (:mod:`envs.config`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path

from envs.config import ConfigError, load_config, param, shown
from neuromorphic_coproc.image import MAX_HIDDEN_LAYERS as MAX_HIDDEN_LAYERS_IMAGE
from neuromorphic_coproc.image import MAX_IMAGE_SIZE
from neuromorphic_coproc.network import Readout

CONFIG_DIR = Path(__file__).parents[1] / "configs"
#: Widest hidden layer a config may ask for: a wider square layer's int8 weights alone pass the image's size
#: limit, so it could never be exported (and its float32 training copies would take gigabytes).
MAX_HIDDEN_WIDTH = math.isqrt(MAX_IMAGE_SIZE)
#: Most hidden layers a config may ask for: what an actor image's description holds.
MAX_HIDDEN_LAYERS = MAX_HIDDEN_LAYERS_IMAGE


class Algo(enum.Enum):
    """Which networks are spiking: ASAC none, HSAC the actor (the paper's method), SSAC actor and critics."""

    ASAC = "asac"
    HSAC = "hsac"
    SSAC = "ssac"

    @property
    def spiking_actor(self) -> bool:
        return self is not Algo.ASAC

    @property
    def spiking_critic(self) -> bool:
        return self is Algo.SSAC


# Defaults of the dock's commands, named once: ``dock.cli`` reads them for its options and help strings.
DEFAULT_ENV = "kenv"  #: ``neurehab train --env``
DEFAULT_ALGO = Algo.HSAC  #: ``--algo``
DEFAULT_CONFIG = "cpu"  #: ``--config``: a shipped config name (``dock/configs``) or a YAML path
DEFAULT_SEED = 1  #: ``--seed``
DEVICES = ("cpu", "cuda")  #: ``--device`` choices; the first is the default
EVAL_EPISODES = 10  #: ``neurehab evaluate --episodes``
EVAL_SEED = 10_000  #: seed of the first evaluation episode (episode i uses EVAL_SEED + i), apart from training's
VALIDATION_SEED = 20_000  #: ``neurehab select``: first validation episode's seed, apart from the evaluation seeds
VALIDATION_EPISODES = 10  #: ``neurehab select --episodes``
#: first held-out population draw's seed (benchmarks/population.py): apart from training's, validation's and evaluation's
POPULATION_SEED = 30_000


@dataclass(frozen=True)
class TrainConfig:
    """SAC and spiking-network hyperparameters (paper, appendix tables)."""

    total_steps: int = param(500_000, "environment steps to train for", low=1, high=10**9)
    buffer_size: int = param(50_000, "replay buffer capacity (transitions)", low=1, high=10**8)
    gamma: float = param(0.99, "discount factor γ", low=0.0, high=1.0)
    tau: float = param(0.005, "Polyak coefficient of the target critics", low=0.0, high=1.0)
    batch_size: int = param(256, "minibatch size", low=1, high=1 << 20)
    learning_starts: int = param(5_000, "random-action steps before learning begins", low=0, high=10**9)
    policy_lr: float = param(3e-4, "actor learning rate (Adam)", low=0.0, high=1.0, low_open=True)
    q_lr: float = param(1e-4, "critic learning rate (Adam)", low=0.0, high=1.0, low_open=True)
    policy_frequency: int = param(2, "actor updates happen every this many critic updates (that many at once)", low=1, high=1000)
    target_network_frequency: int = param(3, "steps between Polyak updates of the target critics", low=1, high=10**6)
    alpha: float = param(0.2, "initial entropy coefficient α", low=0.0, high=100.0)
    autotune: bool = param(True, "learn log α towards the target entropy −|A|")
    hidden: tuple[int, ...] = param((512, 512, 384), "hidden layer widths of actor and critics")
    time_steps: int = param(16, "T: spiking time steps per forward pass", low=1, high=1024)
    beta_init: float = param(1.0, "initial membrane decay β (trainable, kept in [0, 1])", low=0.0, high=1.0)
    threshold_init: float = param(2.0, "initial threshold V_th (trainable)", low=0.0, high=100.0, low_open=True)
    surrogate_slope: float = param(10.0, "fast-sigmoid surrogate slope k", low=0.0, high=1000.0, low_open=True)
    readout: Readout = param(Readout.LAST, "what the spiking actor's decoders read: the last hidden layer's spikes at the final time step (last: the paper's OWS) or their mean over the time steps (rate)", choices=tuple(Readout))
    init_gain: float = param(3.0, "scale on PyTorch's default weight init so that every spiking layer fires", low=0.0, high=100.0, low_open=True)
    spike_matmul_bf16: bool = param(False, "train with spike × weight products in bfloat16 (CPU AMX/AVX-512 BF16 lever)")
    ann_matmul_bf16: bool = param(False, "ANN critic/actor hidden-layer products in bfloat16 with float32 master weights, where the CPU has AMX or AVX-512-BF16 (ignored elsewhere)")
    patient: str = param("", "the patients training meets: a shipped profile (constant …) or population (clinic) name, or a YAML path; '' is the env's own default (constant)")
    checkpoint_every: int = param(10_000, "steps between checkpoints (plus one at the end)", low=1, high=10**9)
    torch_threads: int = param(0, "torch intra-op threads (0: torch's default)", low=0, high=1024)

    def __post_init__(self) -> None:
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ConfigError(f"config key 'hidden' = {list(self.hidden)!r} must be a non-empty list of positive widths")
        if len(self.hidden) > MAX_HIDDEN_LAYERS or max(self.hidden) > MAX_HIDDEN_WIDTH:
            raise ConfigError(f"config key 'hidden' = {shown(list(self.hidden))} must have at most {MAX_HIDDEN_LAYERS} "
                              f"layers of at most {MAX_HIDDEN_WIDTH} neurons (what an actor image holds)")


def shipped_configs() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def load_train_config(source: str | Path | dict | None = None, **overrides) -> TrainConfig:
    """A TrainConfig from a shipped name (``paper``, ``cpu``, ``smoke``), a YAML path, a mapping or defaults."""
    if isinstance(source, (str, Path)) and not Path(source).suffix:
        path = CONFIG_DIR / f"{source}.yaml"
        if not path.is_file():
            raise ConfigError(f"unknown training config {str(source)!r}; shipped: {', '.join(shipped_configs())} (or a YAML path)")
        source = path
    return load_config(TrainConfig, source, **overrides)
