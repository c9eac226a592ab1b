"""Sweep and search specs: one YAML file each, every key checked, every error one line naming file and key.

A **sweep spec** (``neurehab sweep``) is a grid of training runs; each grid point is trained, evaluated and
optimised in its own run folder, as ``neurehab train``, ``evaluate`` and ``optimize`` make them by hand::

    version: 1
    name: smoke-grid                # names the results file and the progress bar
    out: runs/sweeps/smoke          # run folders: OUT/ENV-ALGO-CONFIG[-FIELDVALUE...]-sSEED (relative: to the spec's cwd)
    grid:
      env: [kenv, denv]             # kenv, denv or Gymnasium ids
      algo: [hsac, asac]            # asac | hsac | ssac
      seed: [1, 2, 3]
      config: [smoke]               # shipped config names or YAML paths (default: cpu)
      train.hidden: [[32, 32], [64, 64]]   # optional: any TrainConfig field, one run per value
                                    # (or a list of such grids: their union, e.g. one config per algo)
    train: {total_steps: 400}       # TrainConfig overrides for every run (as neurehab train --steps does)
    select: {enabled: true, every: 10000, episodes: 10}   # optional: neurehab select (validation episodes)
    evaluate: {episodes: 10}        # deterministic-policy episodes from seed 10000, as neurehab evaluate
    optimize: {enabled: true, episodes: 20, max_steps: 100}   # neurehab optimize on spiking actors
    resources: {cpus: 1, memory_gb: 2}   # per run: Ray's num_cpus (and torch's threads), memory
    report: {seeds: benchmarks/results/seeds.json, episodes: 20}   # optional: the seeds table of the runs
                                    # (or denv_pace: JSON, sb3_seeds: [1, 2]: the DENV pace table)

A **search spec** (``neurehab tune``) is one training setup and the fields to search::

    version: 1
    name: smoke-search
    out: runs/tune/smoke
    env: kenv
    algo: hsac
    seed: 1
    config: smoke
    train: {total_steps: 400, checkpoint_every: 100}
    search:                                   # TrainConfig fields (train.) or the env's config (env.)
      train.policy_lr: {loguniform: [1.0e-5, 1.0e-3]}
      train.q_lr: {choice: [1.0e-4, 3.0e-4]}
      env.weights.progress: {uniform: [2.0, 8.0]}
    samples: 4                                # trials
    scheduler: {grace_period: 1, reduction_factor: 2}   # ASHA, in reports (one per checkpoint)
    evaluate: {episodes: 2}                   # per report, on the env with its default config
    resources: {cpus: 1}

Relative paths (``out``, config YAML paths, ``report.seeds``) are taken relative to the working directory the
command runs in, as ``neurehab train --out`` is.
"""

from __future__ import annotations

import dataclasses
import enum
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

import envs
from dock.train.config import (DEFAULT_CONFIG, EVAL_EPISODES, VALIDATION_EPISODES, VALIDATION_SEED, Algo, TrainConfig,
                               load_train_config)
from envs.config import MAX_SEED, ConfigError, from_mapping, param, read_yaml, shown, validate

SPEC_VERSION = 1


class SpecError(ConfigError):
    """A spec that cannot be run: the message is one line naming the file, the key and what is allowed."""


class Distribution(enum.Enum):
    """How ``neurehab tune`` samples one searched field (Ray Tune's sampling functions of the same name)."""

    UNIFORM = "uniform"  #: [low, high], uniform
    LOGUNIFORM = "loguniform"  #: [low, high], uniform in log space; 0 < low < high
    CHOICE = "choice"  #: a list of values, one drawn uniformly
    RANDINT = "randint"  #: [low, high), integers


# -- sections (envs.config's machinery: unknown keys and out-of-range values name the key) ------------------
@dataclass(frozen=True)
class Resources:
    """What one run asks of a machine. ``cpus`` is Ray's ``num_cpus`` for the run and the torch threads it
    trains with when its config leaves ``torch_threads`` at 0, so runs on one node never share a core."""

    cpus: int = param(1, "CPUs reserved per run (Ray num_cpus); torch threads when the config says 0", low=1, high=1024)
    memory_gb: float = param(0.0, "memory reserved per run in GiB (Ray memory; 0: no reservation)", unit="GiB", low=0.0, high=4096.0)


@dataclass(frozen=True)
class SelectStep:
    """``neurehab select`` after training: the best of the run's kept actors on validation episodes becomes its
    actor (:mod:`dock.train.selection`); off by default, so a run's actor is its final one."""

    enabled: bool = param(False, "choose the run's actor among those it kept, on validation episodes")
    every: int = param(0, "only kept actors of steps that are multiples of this, and the final one (0: all)", low=0, high=10**9)
    episodes: int = param(VALIDATION_EPISODES, f"validation episodes per kept actor (seeds from {VALIDATION_SEED})", low=1, high=100_000)
    pace: bool = param(False, "DENV: prefer the most validation episodes at the prescribed pace, then the return")


@dataclass(frozen=True)
class EvaluateStep:
    """The evaluation after training: ``episodes`` deterministic episodes from seed 10000 (neurehab evaluate)."""

    episodes: int = param(EVAL_EPISODES, "deterministic-policy evaluation episodes", low=1, high=100_000)


@dataclass(frozen=True)
class OptimizeStep:
    """``neurehab optimize`` after evaluation, for spiking actors (ASAC runs skip it)."""

    enabled: bool = param(True, "run the SPTTQ optimiser on spiking actors")
    episodes: int = param(20, "episodes per cut-off", low=1, high=100_000)
    max_steps: int = param(0, "cap each episode at this many RL steps (0: the env's own end)", low=0, high=10**7)
    cutoffs: tuple[int, ...] = param((), "only these cut-offs (T is always added; empty: all of T..1)")


@dataclass(frozen=True)
class ReportStep:
    """After the grid: the training issue's tables over the finished runs (a source checkout only):
    ``benchmarks/seeds.py`` (the seeds table) and ``benchmarks/denv_pace.py`` (DENV's pace and SB3 SAC beside it)."""

    seeds: str = param("", "write the seeds table's JSON here (empty: no seeds table)")
    denv_pace: str = param("", "write the DENV pace table's JSON here (empty: no pace table); the grid's DENV runs only")
    sb3_seeds: tuple[int, ...] = param((), "the pace table's Stable-Baselines3 SAC seeds (trained once, kept in runs/sb3-denv-STEPSsteps)")
    sb3_steps: int = param(30_000, "the SB3 seeds' training steps: the grid's own budget, for a side-by-side table", low=1, high=10**9)
    episodes: int = param(20, "evaluation episodes of the report", low=1, high=100_000)


@dataclass(frozen=True)
class AshaStep:
    """ASHA's rungs, counted in reports (one per checkpoint of a trial)."""

    grace_period: int = param(1, "reports every trial gets before it can be stopped", low=1, high=10**6)
    reduction_factor: int = param(2, "keep the best 1/this of trials at each rung", low=2, high=100)


# -- the specs ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainJob:
    """One grid point: train, evaluate, optimise in ``run_dir`` (picklable: it travels to a Ray worker).

    ``config`` is a shipped name or an absolute YAML path and ``overrides`` the TrainConfig fields set on top,
    exactly what ``neurehab train --config CONFIG --steps N`` resolves."""

    key: str
    env: str
    algo: str
    seed: int
    config: str
    overrides: dict[str, Any]
    run_dir: Path
    cpus: int = 1
    eval_episodes: int = EVAL_EPISODES
    optimize: OptimizeStep | None = None
    select: SelectStep | None = None

    def train_config(self) -> TrainConfig:
        return load_train_config(self.config, **self.overrides)


@dataclass(frozen=True)
class SweepSpec:
    path: Path
    name: str
    out: Path
    jobs: list[TrainJob]
    resources: Resources
    report: ReportStep


@dataclass(frozen=True)
class SearchField:
    """One searched field: ``train.NAME`` (TrainConfig) or ``env.A.B`` (the env's config), and its sampling."""

    key: str
    distribution: Distribution
    values: tuple[Any, ...]

    @property
    def target(self) -> str:
        return self.key.split(".", 1)[0]

    @property
    def path(self) -> tuple[str, ...]:
        return tuple(self.key.split(".")[1:])


@dataclass(frozen=True)
class TuneSpec:
    path: Path
    name: str
    out: Path
    env: str
    algo: str
    seed: int
    config: str
    train: dict[str, Any]
    search: list[SearchField]
    samples: int
    scheduler: AshaStep
    evaluate: EvaluateStep
    resources: Resources = field(default_factory=Resources)

    @property
    def reports(self) -> int:
        """Reports a full-length trial makes: one per periodic checkpoint (and one at the end when the budget is
        not a multiple of ``checkpoint_every``) — ASHA's ``max_t``."""
        cfg = load_train_config(self.config, **self.train)
        return math.ceil(cfg.total_steps / cfg.checkpoint_every)


# -- parsing --------------------------------------------------------------------------------------------------
SWEEP_KEYS = ("version", "name", "out", "grid", "train", "select", "evaluate", "optimize", "resources", "report")
GRID_KEYS = ("env", "algo", "seed", "config")
TUNE_KEYS = ("version", "name", "out", "env", "algo", "seed", "config", "train", "search", "samples", "scheduler",
             "evaluate", "resources")


def _fail(path: Path, msg: str) -> SpecError:
    return SpecError(f"spec {str(path)!r}: {msg}")


def _read(path: Path, allowed: Sequence[str], what: str) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise SpecError(f"{what} spec {str(path)!r} does not exist")
    doc = read_yaml(path)
    if not isinstance(doc, Mapping):
        raise _fail(path, f"must be a mapping at the top level (keys: {', '.join(allowed)})")
    unknown = [k for k in doc if k not in allowed]
    if unknown:
        raise _fail(path, f"unknown key {unknown[0]!r}; allowed: {', '.join(allowed)}")
    if doc.get("version") != SPEC_VERSION or isinstance(doc.get("version"), bool):  # true == 1 in Python
        raise _fail(path, f"version must be {SPEC_VERSION}, got {shown(doc.get('version'))}")
    for key in ("name", "out"):
        if not isinstance(doc.get(key), str) or not doc[key].strip():
            raise _fail(path, f"{key!r} must be a non-empty string, got {doc.get(key)!r}")
    return dict(doc)


def _section(path: Path, cls: type, doc: Mapping[str, Any], key: str):
    value = doc.get(key)
    if value is None:  # absent or empty: the defaults
        value = {}
    if not isinstance(value, Mapping):  # e.g. ``optimize: false``, which must not mean the defaults (enabled)
        fields = ", ".join(f.name for f in dataclasses.fields(cls))
        raise _fail(path, f"{key!r} must be a mapping of {fields}, got {shown(value)}")
    try:
        return from_mapping(cls, value, prefix=f"{key}.")
    except ConfigError as exc:
        raise _fail(path, str(exc)) from None


def _config_source(path: Path, value: Any) -> str:
    """A shipped config name as is; a YAML path made absolute (it travels to workers)."""
    if not isinstance(value, str) or not value:
        raise _fail(path, f"config {value!r} must be a shipped config name or a YAML path")
    return value if not Path(value).suffix else str(Path(value).resolve())


def _env_name(path: Path, value: Any) -> str:

    if not isinstance(value, str) or not value:
        raise _fail(path, f"env {value!r} must be kenv, denv or a Gymnasium id")
    try:
        gym.spec(envs.resolve_env_id(value))
    except gym.error.Error:
        raise _fail(path, f"env {value!r} is not kenv, denv or a registered Gymnasium id") from None
    return value


def _algo(path: Path, value: Any) -> str:
    try:
        return Algo(value).value
    except ValueError:
        raise _fail(path, f"algo {value!r} is not one of {', '.join(a.value for a in Algo)}") from None


def _seed(path: Path, value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= MAX_SEED:
        raise _fail(path, f"seed {shown(value)} must be an integer in [0, {MAX_SEED}]")
    return value


def _train_overrides(path: Path, value: Any, key: str = "train") -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise _fail(path, f"{key!r} must be a mapping of training config fields, got {value!r}")
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = [k for k in value if k not in names]
    if unknown:
        raise _fail(path, f"unknown training config key '{key}.{unknown[0]}'; allowed: {', '.join(sorted(names))}")
    return dict(value)


def _label(value: Any) -> str:
    """A grid value as it appears in a run folder's name: ``[64, 64]`` → ``64x64``, ``0.0003`` → ``0.0003``."""
    if isinstance(value, (list, tuple)):
        return "x".join(_label(v) for v in value)
    return str(value).replace("/", "_").replace(" ", "")


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Parse and check a sweep spec (module docstring); every grid point's training config is resolved, so a bad
    key or value anywhere is a :class:`SpecError` before anything runs. ``grid`` is one grid or a list of grids
    (their union, as scikit-learn's ``ParameterGrid`` takes a list of dicts): e.g. each algorithm with its own
    config."""
    path = Path(path)
    doc = _read(path, SWEEP_KEYS, "sweep")
    grid = doc.get("grid")
    grids = grid if isinstance(grid, list) and grid else [grid]
    base = _train_overrides(path, doc.get("train"))
    select = _section(path, SelectStep, doc, "select")
    evaluate = _section(path, EvaluateStep, doc, "evaluate")
    optimize = _section(path, OptimizeStep, doc, "optimize")
    resources = _section(path, Resources, doc, "resources")
    report = _section(path, ReportStep, doc, "report")
    out = Path(doc["out"]).resolve()
    jobs: list[TrainJob] = []
    seen: set[str] = set()
    for one in grids:
        for env, algo, config, overrides, label, seed in _grid_points(path, one, base):
            key = f"{env.replace('/', '_')}-{algo}-{label}-s{seed}"
            if key in seen:
                raise _fail(path, f"the grid names run {key!r} twice (a repeated value?)")
            seen.add(key)
            spiking = Algo(algo).spiking_actor
            jobs.append(TrainJob(key=key, env=env, algo=algo, seed=seed, config=config, overrides=overrides,
                                 run_dir=out / key, cpus=resources.cpus, eval_episodes=evaluate.episodes,
                                 optimize=optimize if optimize.enabled and spiking else None,
                                 select=select if select.enabled else None))
    return SweepSpec(path=path, name=doc["name"], out=out, jobs=jobs, resources=resources, report=report)


def _grid_points(path: Path, grid: Any, base: Mapping[str, Any]):
    """One grid's points as ``(env, algo, config, overrides, label, seed)``, each training config resolved."""
    if not isinstance(grid, Mapping):
        raise _fail(path, f"'grid' must be a mapping with keys {', '.join(GRID_KEYS)} (and train.FIELD), or a list "
                          f"of such mappings, got {grid!r}")
    axes: dict[str, list[Any]] = {}
    for key, values in grid.items():
        if key not in GRID_KEYS and not str(key).startswith("train."):
            raise _fail(path, f"unknown grid key {key!r}; allowed: {', '.join(GRID_KEYS)} and train.FIELD")
        if not isinstance(values, list) or not values:
            raise _fail(path, f"grid key {key!r} must be a non-empty list, got {values!r}")
        axes[str(key)] = list(values)
    for key in ("env", "algo", "seed"):
        if key not in axes:
            raise _fail(path, f"grid lacks {key!r} (a list)")
    envs_ = [_env_name(path, v) for v in axes.pop("env")]
    algos = [_algo(path, v) for v in axes.pop("algo")]
    seeds = [_seed(path, v) for v in axes.pop("seed")]
    configs = [_config_source(path, v) for v in axes.pop("config", [DEFAULT_CONFIG])]
    train_axes = _train_overrides(path, {k[len("train."):]: v for k, v in axes.items()}, "grid.train")
    names = list(train_axes)
    for env, algo, config, values, seed in itertools.product(envs_, algos, configs, itertools.product(*train_axes.values()), seeds):
        overrides = {**base, **dict(zip(names, values))}
        try:
            load_train_config(config, **overrides)
        except ConfigError as exc:
            raise _fail(path, f"config {config!r} with {overrides}: {exc}") from None
        label = Path(config).stem + "".join(f"-{n}{_label(v)}" for n, v in zip(names, values))
        yield env, algo, config, overrides, label, seed


def _env_config_class(env: str):

    entry = gym.spec(envs.resolve_env_id(env)).entry_point
    if entry == "envs.kinematic:KinematicEnv":
        return envs.KinematicConfig
    if entry == "envs.dynamic:DynamicEnv":
        return envs.DynamicConfig
    return None


def _check_env_path(path: Path, env: str, key: str, dotted: tuple[str, ...]) -> dataclasses.Field:
    cls = _env_config_class(env)
    if cls is None:
        raise _fail(path, f"search key {key!r}: env {env!r} has no NeuRehab config to search (kenv or denv only)")
    f = None
    for i, name in enumerate(dotted):
        fields = {x.name: x for x in dataclasses.fields(cls)} if cls is not None else {}
        if name not in fields:
            where = ".".join(("env",) + dotted[:i]) or "env"
            raise _fail(path, f"unknown search key {key!r}: {where} has no field {name!r}; allowed: {', '.join(sorted(fields))}")
        f = fields[name]
        nested = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        cls = type(nested) if dataclasses.is_dataclass(nested) else None
    if cls is not None:
        raise _fail(path, f"search key {key!r} names a group of fields; name one of them ({key}.FIELD)")
    return f


def _check_values(path: Path, key: str, dist: Distribution, values: Sequence[Any], check) -> None:
    """Each value a search can draw, through the field's own loader (``check``: raises :class:`ConfigError`), so
    a NaN, a wrong type or an out-of-range value is refused here and not in a trial; ``randint``'s high is
    exclusive."""
    drawn = [values[0], values[1] - 1] if dist is Distribution.RANDINT else list(values)
    for v in drawn:
        try:
            check(v)
        except ConfigError as exc:
            raise _fail(path, f"search key {key!r}: {shown(v)} is outside the field's range or not of its type ({exc})") from None


def _search_field(path: Path, env: str, key: Any, value: Any, config: str, train: Mapping[str, Any]) -> SearchField:
    key = str(key)
    target, _, rest = key.partition(".")
    if target not in ("train", "env") or not rest:
        raise _fail(path, f"search key {key!r} must be train.FIELD or env.FIELD[.FIELD] (e.g. env.weights.progress)")
    if not isinstance(value, Mapping) or len(value) != 1:
        raise _fail(path, f"search key {key!r} needs one of {', '.join(d.value for d in Distribution)}: VALUES, got {value!r}")
    (kind, values), = value.items()
    try:
        dist = Distribution(kind)
    except ValueError:
        raise _fail(path, f"search key {key!r}: {kind!r} is not one of {', '.join(d.value for d in Distribution)}") from None
    if not isinstance(values, list) or not values:
        raise _fail(path, f"search key {key!r}: {dist.value} needs a list, got {values!r}")
    if dist is not Distribution.CHOICE:
        nums = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        if len(values) != 2 or not nums or not values[0] < values[1]:
            raise _fail(path, f"search key {key!r}: {dist.value} needs [low, high] with low < high, got {values!r}")
        if dist is Distribution.LOGUNIFORM and values[0] <= 0:
            raise _fail(path, f"search key {key!r}: loguniform needs 0 < low, got {values[0]!r}")
    if target == "train":
        fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
        if rest not in fields:
            raise _fail(path, f"unknown search key {key!r}; training config fields: {', '.join(sorted(fields))}")
        f = fields[rest]

        def check(v: Any) -> None:
            load_train_config(config, **{**train, rest: v})
    else:
        dotted = tuple(rest.split("."))
        f = _check_env_path(path, env, key, dotted)
        root = _env_config_class(env)

        def check(v: Any) -> None:
            nested: Any = v
            for name in reversed(dotted):
                nested = {name: nested}
            validate(from_mapping(root, nested))
    if dist in (Distribution.UNIFORM, Distribution.LOGUNIFORM) and f.type in ("int", int):
        raise _fail(path, f"search key {key!r} is an integer field; sample it with randint [low, high) or choice")
    _check_values(path, key, dist, values, check)
    return SearchField(key=key, distribution=dist, values=tuple(values))


def load_tune_spec(path: str | Path) -> TuneSpec:
    """Parse and check a search spec (module docstring)."""
    path = Path(path)
    doc = _read(path, TUNE_KEYS, "search")
    env = _env_name(path, doc.get("env", "kenv"))
    algo = _algo(path, doc.get("algo", Algo.HSAC.value))
    seed = _seed(path, doc.get("seed", 1))
    config = _config_source(path, doc.get("config", DEFAULT_CONFIG))
    train = _train_overrides(path, doc.get("train"))
    try:
        load_train_config(config, **train)
    except ConfigError as exc:
        raise _fail(path, str(exc)) from None
    search = doc.get("search")
    if not isinstance(search, Mapping) or not search:
        raise _fail(path, "'search' must map at least one train.FIELD or env.FIELD to a distribution")
    fields = [_search_field(path, env, k, v, config, train) for k, v in search.items()]
    samples = doc.get("samples", 4)
    if not isinstance(samples, int) or isinstance(samples, bool) or samples < 1:
        raise _fail(path, f"samples must be an integer ≥ 1, got {samples!r}")
    return TuneSpec(path=path, name=doc["name"], out=Path(doc["out"]).resolve(), env=env, algo=algo, seed=seed,
                    config=config, train=train, search=fields, samples=samples,
                    scheduler=_section(path, AshaStep, doc, "scheduler"), evaluate=_section(path, EvaluateStep, doc, "evaluate"),
                    resources=_section(path, Resources, doc, "resources"))
