"""``neurehab optimize``: the τ rules on constructed curves, budgets, pricing, the lockstep sweep's accounting and
SLeaky carry, the int8 backend, the CLI and export picking up the choice."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from dock.spttq.budget import Budget, BudgetError, Metric, Statistic, budget_from_dict, load_budget
from dock.train.evaluation import evaluate
from dock.train.networks import SpikingActor
from dock.spttq.sweep import (
    Backend,
    OptimizeError,
    _OutputStats,
    _torch_row,
    cutoff_list,
    episode_time_steps,
    keep_carried_rows,
    run_sweep,
)
from dock.spttq.cli import main as optimize_main
from dock.train.run_folder import read_choice
from dock.spttq.pricing import AffinePricing
from dock.spttq.rules import (
    ChoiceError,
    Rule,
    SweepRow,
    choose,
    plateau_cutoff,
    return_threshold,
    smallest_cutoff,
    variance_cutoff,
)
from dock.train.snn import NeuronKind, SpikingParams
from neuromorphic_coproc.profiles import NetworkShape, load_profile
from neuromorphic_coproc.quant import Quantisation

ARTIFACTS = Path(__file__).resolve().parents[1] / "dock" / "artifacts"
L, S = NeuronKind.LEAKY, NeuronKind.SLEAKY


# ---------------------------------------------------------------------------------------------- constructed rows
def row(neuron: NeuronKind, k: int, ret: float, *, T: int = 8, std: float = 0.0, episodes: int = 50, var: float = 0.0,
        spikes: float | None = None, latency: float | None = None, energy: float = 1.0) -> SweepRow:
    """A sweep row whose cost figures grow with k (as a real sweep's do) unless given."""
    spikes = 100.0 * k if spikes is None else spikes
    latency = 10.0 * k if latency is None else latency
    return SweepRow(neuron=neuron, cutoff=k, T=T, source="test", episodes=episodes, mean_return=ret, std_return=std,
                    mean_length=100.0, std_length=0.0, spikes_per_rl_step=spikes, spikes_per_rl_step_max=2 * spikes,
                    spikes_per_layer=(spikes / 2, spikes / 2), spikes_per_time_step=spikes / k,
                    time_steps_per_rl_step=float(k), time_steps_per_episode=float(T + 99 * k), synops_per_rl_step=0.0,
                    latency_us=latency, latency_max_us=latency * 1.5, energy_uj=energy, energy_max_uj=energy * 2,
                    energy_per_episode_uj=energy * 100, output_variance=var)


def curve(neuron: NeuronKind, returns: dict[int, float], **kw) -> list[SweepRow]:
    return [row(neuron, k, r, **kw) for k, r in sorted(returns.items(), reverse=True)]


def test_threshold_is_delta_times_baseline_and_tolerates_negative_returns():
    assert return_threshold(1000.0, 0.98) == pytest.approx(980.0)
    assert return_threshold(-150.0, 0.98) == pytest.approx(-153.0)  # δ·r_b = −147 would demand more than r_b


def test_smallest_returns_the_smallest_passing_cutoff_not_the_first_failing_one():
    c = curve(S, {8: 100, 7: 99, 6: 98.5, 5: 97, 4: 99, 3: 90, 2: 50, 1: 10})
    # Algorithm 3's letter breaks at k = 5 (97 < 98) and returns 5; we return the smallest k meeting 98: k = 4
    assert smallest_cutoff(c, 98.0) == 4
    assert smallest_cutoff(c, 101.0) is None
    rows = curve(L, {8: 100, 7: 90, 6: 80, 5: 70, 4: 60, 3: 50, 2: 40, 1: 30}) + c
    choice = choose(rows, Rule.SMALLEST, 0.98)
    assert (choice.neuron, choice.tau, choice.threshold) == (S, 4, pytest.approx(98.0))
    assert choice.per_neuron == {L: 8, S: 4}
    assert not choice.contiguous and any("noise" in n for n in choice.notes)  # k = 5 fails above the pass at 4


def test_smallest_prefers_fewer_time_steps_then_fewer_spikes_then_sleaky():
    leaky = curve(L, {8: 100, 4: 99, 3: 99})
    sleaky = curve(S, {8: 100, 4: 99, 3: 97})
    assert choose(leaky + sleaky, Rule.SMALLEST, 0.98).row.neuron is L  # Leaky reaches k = 3, SLeaky only 4
    same_k = curve(L, {8: 100, 4: 99}) + [row(S, 8, 100), row(S, 4, 99, spikes=300)]
    assert choose(same_k, Rule.SMALLEST, 0.98).row.neuron is S  # fewer spikes at the same k
    tie = curve(L, {8: 100, 4: 99}) + curve(S, {8: 100, 4: 99})
    assert choose(tie, Rule.SMALLEST, 0.98).row.neuron is S  # a full tie: the paper's deployed neuron


def test_sleaky_failing_everywhere_falls_back_to_leaky_and_says_so():
    rows = curve(L, {8: 100, 6: 99, 4: 50}) + curve(S, {8: 90, 6: 80, 4: 10})
    choice = choose(rows, Rule.SMALLEST, 0.98)
    assert (choice.neuron, choice.tau) == (L, 6)
    assert choice.per_neuron[S] is None and any("SLeaky has no cut-off" in n for n in choice.notes)


def test_a_sweep_without_its_leaky_baseline_is_refused():
    with pytest.raises(ChoiceError, match="no Leaky row at k = T"):
        choose(curve(S, {8: 100, 4: 99}), Rule.SMALLEST)


def test_plateau_ends_at_the_first_significant_drop():
    # SE = 10/√50 ≈ 1.41, band = 2·√2·1.41 = 4.0: 97 stays on the plateau, 95 is a significant drop
    c = curve(S, {8: 100, 7: 99, 6: 97, 5: 95, 4: 99, 3: 60, 2: 40, 1: 20}, std=10.0)
    assert plateau_cutoff(c, z=2.0) == 6
    assert plateau_cutoff(c, z=4.0) == 4  # a wider band: 95 is within noise, 60 is not
    noiseless = curve(S, {8: 100, 7: 100, 6: 99.9}, std=0.0)
    assert plateau_cutoff(noiseless) == 7  # with no spread any drop is significant
    rows = curve(L, {8: 100, 7: 80, 6: 70}, std=10.0) + curve(S, {8: 100, 7: 99, 6: 97, 5: 95}, std=10.0)
    choice = choose(rows, Rule.PLATEAU)
    assert (choice.neuron, choice.tau, choice.per_neuron) == (S, 6, {L: 8, S: 6})


def test_variance_rule_walks_down_until_the_output_variance_exceeds_the_limit():
    c = [row(S, k, 100, var=v) for k, v in zip(range(8, 0, -1), (0.0, 1e-4, 5e-4, 9e-4, 2e-3, 1e-4, 5e-3, 1e-2))]
    assert variance_cutoff(c, 1e-3) == 5  # k = 4 exceeds; the dip back at k = 3 is past the first excess
    assert variance_cutoff(c, 1e-5) == 8
    assert variance_cutoff([replace(r, output_variance=math.nan) for r in c], 1e-3) is None
    rows = [row(L, 8, 100, var=0.0), row(L, 4, 100, var=1.0)] + c
    assert choose(rows, Rule.VARIANCE, variance_limit=1e-3).tau == 5
    with pytest.raises(ChoiceError, match="per-time-step outputs"):
        choose([replace(r, output_variance=math.nan) for r in rows], Rule.VARIANCE)


# ---------------------------------------------------------------------------------------------- budgets
def test_budget_file_format(tmp_path):
    doc = {"version": 1, "profile": "loihi", "spikes_per_rl_step": 500, "latency_us": {"mean": 60, "max": 90},
           "deadline_misses": 0, "bus_load": {"max": 0.5}}
    b = budget_from_dict(doc)
    assert b.limits == {(Metric.SPIKES_PER_RL_STEP, Statistic.MEAN): 500.0, (Metric.LATENCY_US, Statistic.MEAN): 60.0,
                        (Metric.LATENCY_US, Statistic.MAX): 90.0, (Metric.DEADLINE_MISSES, Statistic.TOTAL): 0.0,
                        (Metric.BUS_LOAD, Statistic.MAX): 0.5}
    assert budget_from_dict(b.as_dict()).limits == b.limits and b.profile == "loihi"
    path = tmp_path / "b.yaml"
    path.write_text("version: 1\nenergy_uj: 2.5\n")
    assert load_budget(path).limits == {(Metric.ENERGY_UJ, Statistic.MEAN): 2.5}
    for bad, match in ((dict(doc, spikes=3), "unknown key 'spikes'"), ({"latency_us": 5}, "lacks 'version: 1'"),
                       ({"version": 2, "latency_us": 5}, "version 2 is not supported"),
                       ({"version": 1, "latency_us": -1}, "latency_us must be a finite number ≥ 0"),
                       ({"version": 1, "latency_us": {"p99": 5}}, "latency_us.p99 is not a statistic"),
                       ({"version": 1, "deadline_misses": {"mean": 1}}, "allowed: total"),
                       ({"version": 1}, "sets no limit"), (None, "is empty")):
        with pytest.raises(BudgetError, match=match):
            budget_from_dict(bad)
    path.write_text("version: 1\nlatency_us: [\n")
    with pytest.raises(BudgetError, match="not valid YAML"):
        load_budget(path)
    with pytest.raises(BudgetError, match="does not exist"):
        load_budget(tmp_path / "missing.yaml")


def test_budget_choice_is_the_best_return_within_delta_that_meets_the_budget():
    rows = (curve(L, {8: 100, 6: 99, 4: 98.5, 2: 60})
            + [row(S, 8, 101), row(S, 6, 100.5), row(S, 4, 99.5), row(S, 2, 98.2)])
    loose = Budget({(Metric.LATENCY_US, Statistic.MEAN): 1000.0})
    assert (lambda c: (c.neuron, c.tau))(choose(rows, Rule.BUDGET, budget=loose)) == (S, 8)  # best return overall
    tight = Budget({(Metric.LATENCY_US, Statistic.MEAN): 45.0, (Metric.DEADLINE_MISSES, Statistic.TOTAL): 0.0})
    choice = choose(rows, Rule.BUDGET, budget=tight)  # ≤ 45 µs leaves k ≤ 4; best return there: SLeaky k = 4
    assert (choice.neuron, choice.tau, choice.rule) == (S, 4, Rule.BUDGET)
    assert any("deadline_misses" in n for n in choice.notes)  # a limit the sweep cannot measure is named
    by_max = Budget({(Metric.LATENCY_US, Statistic.MAX): 45.0})  # max = 1.5 × mean here: only k = 2 fits
    assert choose(rows, Rule.BUDGET, budget=by_max).tau == 2
    with pytest.raises(ChoiceError, match=r"meets the budget.*closest: .* latency_us mean"):
        choose(rows, Rule.BUDGET, budget=Budget({(Metric.LATENCY_US, Statistic.MEAN): 5.0}))


# ---------------------------------------------------------------------------------------------- accounting, pricing
def test_cutoffs_and_time_step_accounting():
    assert cutoff_list(16) == list(range(16, 0, -1))
    assert cutoff_list(16, [6, 3, 6]) == [16, 6, 3]
    with pytest.raises(OptimizeError, match="cut-off 17 is outside"):
        cutoff_list(16, [17])
    assert episode_time_steps(750, 16, 6) == 16 + 749 * 6 == 4510
    assert episode_time_steps(750, 16, 16) == 12000


def test_affine_pricing_matches_the_profile_cost_model():
    profile = load_profile("loihi")
    shape = NetworkShape(obs_dim=5, act_dim=1, hidden=(128, 96), T=16, quant=Quantisation.INT8)
    model = profile.cost_model(shape)
    pricing = AffinePricing.probe(model, shape.hidden)
    rng = np.random.default_rng(0)
    spikes = rng.integers(0, 2000, size=(6, 2))
    active = rng.integers(0, 1500, size=(6, 2))
    ks = rng.integers(1, 17, size=6)
    outs = rng.integers(0, 96, size=6)
    got = pricing.price(spikes.astype(float), active.astype(float), ks, outs.astype(float))
    for i in range(6):
        est = model.estimate(spikes[i].tolist(), active[i].tolist(), int(ks[i]), int(outs[i]))
        np.testing.assert_allclose(got[i], [est.latency_us, est.energy_uj, est.synops], rtol=1e-12)
    all_active = pricing.price(spikes[:1].astype(float), None, 16, outs[:1].astype(float))[0]
    est = model.estimate(spikes[0].tolist(), [16 * 128, 16 * 96], 16, int(outs[0]))
    assert all_active[0] == pytest.approx(est.latency_us, rel=1e-12)


def test_output_stats_stable_points_and_suffix_variance():
    stats = _OutputStats(T=4, eps=0.1)
    # one RL step, two episodes: column 0 settles from time step 2; column 1 only at the last step
    u = torch.tensor([[[0.9], [0.0]], [[0.52], [0.5]], [[0.5], [0.0]], [[0.5], [0.5]]])
    stats.add(u, 0, np.array([2.0]), np.array([1.0]))
    assert stats.histogram.tolist() == [0, 0, 1, 0, 1]  # stable points 2 and 4
    var = stats.variance()
    col0 = [np.var([0.9, 0.52, 0.5, 0.5]), np.var([0.52, 0.5, 0.5]), np.var([0.5, 0.5]), 0.0]
    col1 = [np.var([0.0, 0.5, 0.0, 0.5]), np.var([0.5, 0.0, 0.5]), np.var([0.0, 0.5]), 0.0]
    np.testing.assert_allclose(var, (np.array(col0) + np.array(col1)) / 2, atol=1e-7)
    assert stats.samples == [pytest.approx([2.8, 2.04, 2.0, 2.0])] and stats.sample_points == [2]


# ---------------------------------------------------------------------------------------------- lockstep sweep
class _Countdown(gym.Env):
    """A test env whose episode length depends on the seed (4..9 steps), so batched episodes end apart."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.left = 4 + int(self.np_random.integers(0, 6))
        self.x = self.np_random.uniform(-1, 1, 3).astype(np.float32)
        return self.x.copy(), {}

    def step(self, action):
        self.left -= 1
        self.x = np.clip(0.8 * self.x + 0.3 * float(action[0]), -1, 1).astype(np.float32)
        return self.x.copy(), float(self.x.sum()), self.left == 0, False, {}


@pytest.mark.parametrize("neuron", [L, S])
def test_lockstep_batch_with_dropouts_matches_episode_by_episode_evaluation(neuron):
    torch.manual_seed(3)
    env = _Countdown()
    actor = SpikingActor(env.observation_space, env.action_space, (16, 12), SpikingParams(time_steps=5))
    actor.eval()
    pricing = AffinePricing.probe(load_profile("loihi").cost_model(
        NetworkShape(obs_dim=3, act_dim=1, hidden=(16, 12), T=5, quant=Quantisation.INT8)), (16, 12))
    seeds = list(range(7))

    class Bar:
        n, total = 0, None

        def update(self, n=1):
            self.n += n

    stats = _torch_row(actor, [_Countdown() for _ in seeds], seeds, neuron, 2, pricing, Bar(), None)
    assert len(set(stats.lengths.tolist())) > 1  # episodes did end apart: rows dropped out of the batch
    ref = evaluate(actor, _Countdown(), len(seeds), seed=0, neuron=neuron.value, timesteps=2)
    np.testing.assert_allclose(stats.returns, ref["returns"], rtol=1e-5, atol=1e-5)
    assert stats.ep_time_steps.tolist() == [episode_time_steps(int(n), 5, 2) for n in stats.lengths]
    assert stats.spikes_layer.sum() / stats.inferences == pytest.approx(ref["spikes_per_step"], rel=1e-6)


def test_dropping_rows_keeps_the_carried_membrane_of_the_others():
    env = _Countdown()
    torch.manual_seed(0)
    actor = SpikingActor(env.observation_space, env.action_space, (8, 6), SpikingParams(time_steps=3))
    actor.set_neuron(S, 2)
    obs = torch.rand(4, 3) * 2 - 1
    actor.act(obs)
    before = [lif.initial(torch.zeros(4, fc.out_features)).clone() for fc, lif in zip(actor.snn.fcs, actor.snn.lifs)]
    keep_carried_rows(actor, torch.tensor([0, 2, 3]), 4)
    for b, fc, lif in zip(before, actor.snn.fcs, actor.snn.lifs):
        assert torch.equal(lif.initial(torch.zeros(3, fc.out_features)), b[[0, 2, 3]])
    actor.reset_mem()  # episode end: nothing carried
    assert not actor.snn.carrying


def _copy_run(tmp_path: Path, name: str = "kenv-hsac-s1", source: Path = ARTIFACTS) -> Path:
    run = tmp_path / name
    shutil.copytree(source / name, run)
    return run


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> Path:
    """A KENV HSAC run trained with the ``smoke`` config (32-32, T = 4); tests copy it before writing into it."""
    from dock.cli import train_main

    run = tmp_path_factory.mktemp("optimize") / "smoke"
    assert train_main(["--env", "kenv", "--algo", "hsac", "--config", "smoke", "--steps", "150", "--out", str(run),
                       "--no-progress"]) == 0
    return run


def test_kenv_sweep_counts_4510_time_steps_at_tau_6(tmp_path):
    run = _copy_run(tmp_path)
    sweep = run_sweep(run, episodes=1, cutoffs=[6], neurons=(S,), progress=False)
    by = {r.cutoff: r for r in sweep.rows}
    assert set(by) == {16, 6} and by[6].mean_length == 750
    assert by[6].time_steps_per_episode == 16 + 749 * 6 == 4510
    assert by[16].time_steps_per_episode == 12000
    assert by[6].time_steps_per_rl_step == pytest.approx(4510 / 750)
    assert by[6].spikes_per_rl_step < by[16].spikes_per_rl_step
    assert by[6].latency_us < by[16].latency_us <= by[16].latency_max_us
    assert by[6].spikes_per_time_step == pytest.approx(by[6].spikes_per_rl_step / by[6].time_steps_per_rl_step)
    assert sum(by[6].spikes_per_layer) == pytest.approx(by[6].spikes_per_rl_step)
    stable = sweep.behaviour["stable_points"]["sleaky"]
    assert sum(stable["histogram"]) == 750 and 1 <= stable["mean"] <= 16


def test_torch_and_int8_sweeps_agree_on_the_accounting(smoke_run, tmp_path):
    run = _copy_run(tmp_path, "smoke", smoke_run.parent)
    torch_sweep = run_sweep(run, episodes=1, cutoffs=[2], progress=False)
    int8_sweep = run_sweep(run, backend=Backend.INT8, episodes=1, cutoffs=[2], progress=False)
    for sweep in (torch_sweep, int8_sweep):
        by = {(r.neuron, r.cutoff): r for r in sweep.rows}
        assert set(by) == {(L, 4), (L, 2), (S, 4), (S, 2)}
        for n in (L, S):  # both neurons: the first RL step runs T = 4, the other 749 run k = 2
            assert by[(n, 2)].mean_length == 750 and by[(n, 2)].time_steps_per_episode == 4 + 749 * 2
            assert by[(n, 4)].time_steps_per_episode == 3000
            assert by[(n, 2)].energy_per_episode_uj == pytest.approx(by[(n, 2)].energy_uj * 750)
    assert not int8_sweep.behaviour["stable_points"] and math.isnan(int8_sweep.rows[0].output_variance)
    assert torch_sweep.behaviour["stable_points"] and not math.isnan(torch_sweep.rows[0].output_variance)
    # the same profile prices both: the int8 image's counts are close to the float actor's
    for t, i in zip(torch_sweep.rows, int8_sweep.rows):
        assert (t.neuron, t.cutoff) == (i.neuron, i.cutoff)
        assert 0.5 < i.latency_us / t.latency_us < 2.0


# ---------------------------------------------------------------------------------------------- CLI
def test_cli_on_a_smoke_run_writes_the_sweep_choice_and_plots(smoke_run, tmp_path, capsys):
    run = _copy_run(tmp_path, "smoke", smoke_run.parent)
    assert optimize_main([str(run), "--episodes", "2", "--max-steps", "40", "--no-progress", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    T = 4
    assert {"tau", "neuron", "delta", "rule", "rows", "chosen"} <= set(doc)
    assert len(doc["rows"]) == 2 * T and doc["rule"] == "smallest" and doc["delta"] == 0.98
    assert doc["chosen"]["cutoff"] == doc["tau"] and doc["chosen"]["neuron"] == doc["neuron"]
    assert doc["chosen"]["mean_return"] >= doc["threshold"]
    out = run / "spttq"
    lines = (out / "sweep.csv").read_text().splitlines()
    assert len(lines) == 1 + 2 * T and "time_steps_per_episode" in lines[0] and "spikes_layer_1" in lines[0]
    assert read_choice(run) == {"neuron": doc["neuron"], "tau": doc["tau"], "rule": "smallest", "delta": 0.98,
                                "path": str(out / "choice.json"), "early_exit": None}  # no --early-exit grid
    pytest.importorskip("matplotlib")
    for name in ("infRew", "infStep", "avgSpikes", "histogram", "lines", "derivative", "cost"):
        assert (out / f"{name}.png").stat().st_size > 1000


def test_export_uses_the_choice_unless_told_otherwise(smoke_run, tmp_path, capsys):
    from dock.cli import export_main, keygen_main

    run = _copy_run(tmp_path, "smoke", smoke_run.parent)
    key = tmp_path / "dock.key"
    assert keygen_main(["--out", str(key)]) == 0
    export = [str(run), "--out", str(tmp_path / "a.img"), "--key", str(key), "--quant", "float32"]
    capsys.readouterr()
    assert export_main(export) == 0
    io = capsys.readouterr()
    assert json.loads(io.out)["settings_from"] == "defaults" and "no RUN_DIR/spttq/choice.json" in io.err
    (run / "spttq").mkdir()
    (run / "spttq" / "choice.json").write_text(json.dumps({"neuron": "sleaky", "tau": 3, "rule": "smallest", "delta": 0.98}))
    assert export_main(export) == 0
    io = capsys.readouterr()
    summary = json.loads(io.out)
    assert (summary["neuron"], summary["tau"], summary["settings_from"]) == ("sleaky", 3, str(run / "spttq" / "choice.json"))
    assert "using " in io.err and "sleaky τ = 3" in io.err
    assert export_main([*export, "--tau", "2"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["neuron"], summary["tau"], summary["settings_from"]) == ("leaky", 2, "command line")
    (run / "spttq" / "choice.json").write_text("{not json")
    assert export_main(export) == 2
    assert "is not valid JSON" in capsys.readouterr().err


def test_cli_budget_nobody_meets_exits_1_and_removes_a_stale_choice(smoke_run, tmp_path, capsys):
    run = _copy_run(tmp_path, "smoke", smoke_run.parent)
    (run / "spttq").mkdir()
    (run / "spttq" / "choice.json").write_text('{"neuron": "sleaky", "tau": 3}')
    budget = tmp_path / "budget.yaml"
    budget.write_text("version: 1\nlatency_us: 0.001\n")
    assert optimize_main([str(run), "--episodes", "1", "--max-steps", "20", "--budget", str(budget), "--no-progress",
                          "--no-plots"]) == 1
    err = capsys.readouterr().err
    assert "meets the budget" in err and "latency_us mean" in err
    assert (run / "spttq" / "sweep.csv").is_file() and read_choice(run) is None
    budget.write_text("version: 1\nlatency_us: 1000\nspikes_per_rl_step: {max: 100000}\n")
    assert optimize_main([str(run), "--episodes", "1", "--max-steps", "20", "--budget", str(budget), "--no-progress",
                          "--no-plots"]) == 0
    doc = json.loads((run / "spttq" / "choice.json").read_text())
    assert doc["rule"] == "budget" and doc["budget"]["latency_us"] == {"mean": 1000.0}


@pytest.mark.parametrize("args, message", [
    (["--delta", "1.5"], "outside (0, 1]"),
    (["--episodes", "0"], "must be at least 1"),
    (["--rule", "fastest"], "invalid choice"),
    (["--rule", "plateau", "--budget", "b.yaml"], "alternatives"),
    (["--rule", "variance", "--on", "int8"], "use --on torch"),
    (["--cutoffs", "6,x"], "comma-separated"),
])
def test_cli_usage_errors_are_one_line_exit_2(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as exc:
        optimize_main([str(tmp_path), *args])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_cli_refuses_bad_runs_with_one_line(tmp_path, capsys):
    assert optimize_main([str(tmp_path / "nope"), "--no-progress"]) == 2
    assert "is not a training run" in capsys.readouterr().err
    ann = _copy_run(tmp_path, "kenv-asac-s1")
    assert optimize_main([str(ann), "--no-progress"]) == 2
    assert "ANN actor" in capsys.readouterr().err
    run = _copy_run(tmp_path)
    assert optimize_main([str(run), "--cutoffs", "17", "--no-progress"]) == 2
    assert "cut-off 17 is outside [1, T = 16]" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nlatency: 3\n")
    assert optimize_main([str(run), "--budget", str(bad), "--no-progress"]) == 2
    assert "unknown key 'latency'" in capsys.readouterr().err


def test_the_readme_budget_example_is_a_valid_budget():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    block = readme.split("A budget file (`dock/spttq/budget.py`", 1)[1].split("```yaml\n", 1)[1].split("```", 1)[0]
    import yaml

    budget = budget_from_dict(yaml.safe_load(block))
    assert budget.profile == "loihi" and (Metric.LATENCY_US, Statistic.MAX) in budget.limits


@pytest.mark.parametrize("readout", ["last", "rate"])
def test_the_decoder_is_charged_for_the_spikes_its_readout_reads(readout):
    """LAST reads the last layer's spikes at the final time step; RATE counts every one of the step's."""
    import gymnasium as gym

    import envs
    from dock.train.networks import SpikingActor
    from dock.spttq.sweep import _SpikeTap
    from neuromorphic_coproc.network import Readout

    torch.manual_seed(3)
    env = gym.make(envs.DYNAMIC_ID)
    actor = SpikingActor(env.observation_space, env.action_space, (16, 12), SpikingParams(time_steps=6, readout=Readout(readout)))
    obs = torch.as_tensor(np.stack([env.observation_space.sample() for _ in range(4)]))
    tap = _SpikeTap(actor)
    tap.attach()
    _, rec, _ = actor.act(obs, record=True)
    rows, _, out = tap.take()
    tap.detach()
    last_layer = actor.snn(actor.normalise(obs)).detach()  # [K, B, N]: the same pass again (Leaky: no carry)
    want = last_layer.sum(dim=(0, 2)) if readout == "rate" else last_layer[-1].sum(dim=1)
    assert np.array_equal(out, want.numpy()) and np.array_equal(rows[:, -1], last_layer.sum(dim=(0, 2)).numpy())


def test_the_library_entry_writes_what_the_command_writes(smoke_run, tmp_path, capsys):
    """``optimise`` (what a sweep's job and the fine-tune call) and ``neurehab optimize`` make the same folder."""
    from dock.spttq.optimise import OptimiseOptions, optimise

    by_hand = _copy_run(tmp_path / "by-hand", "smoke", smoke_run.parent)
    assert optimize_main([str(by_hand), "--episodes", "1", "--max-steps", "30", "--no-progress", "--no-plots"]) == 0
    library = _copy_run(tmp_path / "library", "smoke", smoke_run.parent)
    result = optimise(library, OptimiseOptions(episodes=1, max_steps=30, plots=False, progress=False))
    assert result.out == library / "spttq" and result.choice is not None and result.refusal is None
    for name in ("sweep.csv", "behaviour.json"):
        assert (library / "spttq" / name).read_bytes() == (by_hand / "spttq" / name).read_bytes(), name
    mine, theirs = (json.loads((r / "spttq" / "choice.json").read_text()) for r in (library, by_hand))
    assert mine.pop("run") == str(library) and theirs.pop("run") == str(by_hand) and mine == theirs
    assert read_choice(library)["tau"] == result.choice.tau


def test_the_library_entry_reports_a_refusal_and_removes_a_stale_choice(smoke_run, tmp_path):
    from dock.spttq.budget import budget_from_dict
    from dock.spttq.optimise import OptimiseOptions, optimise
    from dock.spttq.rules import Rule

    run = _copy_run(tmp_path / "refused", "smoke", smoke_run.parent)
    (run / "spttq").mkdir()
    (run / "spttq" / "choice.json").write_text('{"neuron": "leaky", "tau": 1}')
    nobody = budget_from_dict({"version": 1, "spikes_per_rl_step": 1e-9})
    result = optimise(run, OptimiseOptions(episodes=1, max_steps=20, rule=Rule.BUDGET, budget=nobody, plots=False,
                                           progress=False))
    assert result.choice is None and "budget" in str(result.refusal)
    assert (run / "spttq" / "sweep.csv").is_file() and not (run / "spttq" / "choice.json").exists()
    with pytest.raises(ValueError, match="a budget chooses by rule budget"):
        optimise(run, OptimiseOptions(budget=nobody, plots=False, progress=False))
