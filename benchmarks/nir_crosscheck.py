"""NIR cross-checks (issue 27, docs/nir.md): our NIR path against implementations we did not write.

1. **ours → snnTorch**: each ``--runs`` actor exported as a NIR graph (``spec_to_graph``, written and read back
   with ``nir.write`` / ``nir.read``) and loaded by snnTorch's ``import_from_nir``, against our float32 emulator,
   on at least ``--observations`` observations recorded closed-loop in the run's environment. Rows: the
   actor as trained (Leaky at T), SLeaky at τ = ``--tau``, and SLeaky at τ with the early exit ``--exit``.
2. **snnTorch → ours**: a network built and trained with snnTorch (``--hidden``, ``--train-steps`` Adam steps)
   and written by its ``export_to_nir``, imported by ``graph_to_spec``, on the emulator against snnTorch
   running the trained network; ``--observations`` standard-normal observations in episodes of 100.
3. **Norse → ours**: a hand-built Affine–LIF–…–Affine graph in Norse's convention read by ``norse.torch.from_nir``
   (dt = 1e-3) against the emulator of its import.

Rows 2 and 3 run Leaky at T = 16 and SLeaky at τ. Rockpool 3.1's ``from_nir`` is probed on a shipped graph
and reported as skipped with its error (docs/nir.md). Figures per row: max |Δaction| (and where every spike
agreed), max |Δmean|, spike mismatches per layer (neuron × time-step entries) beside the reference's spike
count, RL steps with any mismatch or another number of time steps. A stack that is not installed is
reported as skipped with the reason.

Usage: ``python benchmarks/nir_crosscheck.py [--runs kenv-hsac-s1,denv-hsac-rate-s1] [--observations 1000]
[--max-steps 750] [--tau 6] [--exit 0.05 2] [--hidden 64,64] [--train-steps 200] [--results
benchmarks/results/nir.json]``.
"""

from __future__ import annotations

import argparse
import importlib.metadata as metadata
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.record import add_results_argument, dist_versions, write_result  # noqa: E402

ARTIFACTS = Path(__file__).resolve().parents[1] / "dock" / "artifacts"
STACKS = ("nir", "nirtorch", "snntorch", "norse", "rockpool", "torch")


def _missing(*dists: str) -> str | None:
    for d in dists:
        try:
            __import__(d)
        except ImportError as exc:
            return f"{d} is not installed ({exc})"
    return None


def _variants(spec: Any, tau: int, exit_rule: Any) -> list[tuple[str, Any]]:
    from neuromorphic_coproc.network import NeuronKind

    sleaky = spec.replace(neuron=NeuronKind.SLEAKY, tau=min(tau, spec.T))
    rows = [("as trained", spec), (f"SLeaky τ = {sleaky.tau}", sleaky)]
    if exit_rule is not None:
        rows.append((f"SLeaky τ = {sleaky.tau}, exit {exit_rule}", sleaky.replace(early_exit=exit_rule)))
    return rows


def _row(check: str, network: str, variant: str, spec: Any, figures: dict[str, Any], seconds: float) -> dict[str, Any]:
    return {"check": check, "network": network, "variant": variant, "neuron": spec.neuron.value, "T": spec.T,
            "tau": spec.tau, "readout": spec.readout.value,
            "early_exit": None if spec.early_exit is None else spec.early_exit.as_json(),
            "hidden": list(spec.hidden), **figures, "seconds": round(seconds, 2)}


def check_ours_to_snntorch(args: argparse.Namespace) -> tuple[list[dict], list[dict]]:
    from dock.image import nir_crosscheck as cc
    from neuromorphic_coproc.nir_graph import read_graph, spec_to_graph, write_graph

    rows, skipped = [], []
    why = _missing("nir", "snntorch")
    if why:
        return rows, [{"check": "ours → snnTorch", "reason": why}]
    import tempfile

    for run in args.runs:
        spec, episodes = cc.record_observations(ARTIFACTS / run, args.observations, args.max_steps)
        for variant, s in _variants(spec, args.tau, args.exit):
            t0 = time.perf_counter()
            with tempfile.TemporaryDirectory() as tmp:  # through the file format, as another stack would get it
                graph = read_graph(write_graph(spec_to_graph(s), Path(tmp) / "actor.nir"))
            net = cc.snntorch_from_nir(graph)
            fig = cc.compare(cc.emulator_trace(s, episodes), cc.stack_trace(net, s, episodes))
            rows.append(_row("ours → snnTorch", run, variant, s, fig, time.perf_counter() - t0))
            print(f"ours → snnTorch {run} {variant}: {fig}", file=sys.stderr)
    return rows, skipped


def check_snntorch_to_ours(args: argparse.Namespace) -> tuple[list[dict], list[dict]]:
    from dock.image import nir_crosscheck as cc
    from neuromorphic_coproc.network import NeuronKind
    from neuromorphic_coproc.nir_graph import graph_to_spec

    why = _missing("nir", "snntorch")
    if why:
        return [], [{"check": "snnTorch → ours", "reason": why}]
    t0 = time.perf_counter()
    net, leaky = cc.train_snntorch_actor(args.obs_dim, args.hidden, args.act_dim, args.T, steps=args.train_steps, seed=0)
    spec = graph_to_spec(cc.snntorch_export(net, args.obs_dim), time_steps=args.T)
    train_s = time.perf_counter() - t0
    episodes = cc.random_episodes(args.obs_dim, max(1, args.observations // 100), 100, seed=1)
    rows = []
    for variant, s in (("Leaky", spec), (f"SLeaky τ = {args.tau}", spec.replace(neuron=NeuronKind.SLEAKY, tau=args.tau))):
        t0 = time.perf_counter()
        fig = cc.compare(cc.stack_trace(cc.SnnTorchNet(net, leaky), s, episodes), cc.emulator_trace(s, episodes))
        rows.append(_row("snnTorch → ours", f"snnTorch-trained ({args.train_steps} steps, export_to_nir)", variant, s,
                         fig, time.perf_counter() - t0 + train_s))
        print(f"snnTorch → ours {variant}: {fig}", file=sys.stderr)
    return rows, []


def check_norse_to_ours(args: argparse.Namespace) -> tuple[list[dict], list[dict]]:
    from dock.image import nir_crosscheck as cc
    from neuromorphic_coproc.network import NeuronKind
    from neuromorphic_coproc.nir_graph import graph_to_spec

    why = _missing("nir", "norse")
    if why:
        return [], [{"check": "Norse → ours", "reason": why}]
    dt = 1e-3
    graph = cc.norse_graph(args.obs_dim, args.hidden, args.act_dim, seed=0, dt=dt)
    spec = graph_to_spec(graph, dt=dt, time_steps=args.T)
    episodes = cc.random_episodes(args.obs_dim, max(1, args.observations // 100), 100, seed=2)
    rows = []
    for variant, s in (("Leaky", spec), (f"SLeaky τ = {args.tau}", spec.replace(neuron=NeuronKind.SLEAKY, tau=args.tau))):
        t0 = time.perf_counter()
        fig = cc.compare(cc.stack_trace(cc.NorseNet(graph, dt), s, episodes), cc.emulator_trace(s, episodes))
        rows.append(_row("Norse → ours", "hand-built graph (R = 1, dt = 1e-3, from_nir)", variant, s, fig,
                         time.perf_counter() - t0))
        print(f"Norse → ours {variant}: {fig}", file=sys.stderr)
    return rows, []


def probe_rockpool(args: argparse.Namespace) -> tuple[list[dict], list[dict]]:
    """Rockpool 3.1 as a fourth reader: its ``from_nir`` on our shipped graph. It fails on nir 1.0's LIF
    (docs/nir.md), so this reports why no row could be made; a Rockpool that reads it is a row to add."""
    why = _missing("nir", "rockpool")
    if why:
        return [], [{"check": "ours → Rockpool", "reason": why}]
    import warnings

    from neuromorphic_coproc.nir_graph import read_graph

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from rockpool.nn.modules.torch.nir import from_nir

            from_nir(read_graph(ARTIFACTS / args.runs[0] / "actor.nir"))
    except Exception as exc:  # noqa: BLE001 - whatever Rockpool raises is the reason there is no row
        return [], [{"check": "ours → Rockpool", "reason": f"rockpool {metadata.version('rockpool')} from_nir fails: "
                     f"{type(exc).__name__}: {exc}"}]
    return [], [{"check": "ours → Rockpool", "reason": "from_nir now reads the graph: a comparison row is still to be written"}]


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of sizes") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: sizes must be positive")
    return sizes


def main(argv: list[str] | None = None) -> int:
    from neuromorphic_coproc.network import EarlyExit

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=lambda t: [r for r in t.split(",") if r], default=["kenv-hsac-s1", "denv-hsac-rate-s1"],
                    help="shipped runs (dock/artifacts) for check 1")
    ap.add_argument("--observations", type=int, default=1000, help="observations per row (at least; default 1000)")
    ap.add_argument("--max-steps", type=int, default=750, help="RL steps per recorded episode at most")
    ap.add_argument("--tau", type=int, default=6, help="SLeaky rows' cut-off")
    ap.add_argument("--exit", nargs=2, default=["0.05", "2"], metavar=("EPS", "M"), help="the early-exit row's rule")
    ap.add_argument("--hidden", type=_sizes, default=(64, 64), help="checks 2 and 3: hidden sizes")
    ap.add_argument("--obs-dim", type=int, default=5)
    ap.add_argument("--act-dim", type=int, default=2)
    ap.add_argument("--T", type=int, default=16)
    ap.add_argument("--train-steps", type=int, default=200, help="check 2: snnTorch training steps")
    ap.add_argument("--checks", default="1,2,3,rockpool", help="which checks to run (default 1,2,3,rockpool: Rockpool's reader probed)")
    add_results_argument(ap, "nir.json")
    args = ap.parse_args(argv)
    args.exit = EarlyExit(eps=float(args.exit[0]), m=int(args.exit[1]))
    chosen = set(args.checks.split(","))
    rows: list[dict] = []
    skipped: list[dict] = []
    for key, fn in (("1", check_ours_to_snntorch), ("2", check_snntorch_to_ours), ("3", check_norse_to_ours),
                    ("rockpool", probe_rockpool)):
        if key in chosen:
            r, s = fn(args)
            rows += r
            skipped += s
    figures = {"versions": dist_versions(STACKS), "rows": rows, "skipped": skipped}
    write_result(args.results, "benchmarks/nir_crosscheck.py", figures, argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
