# The training issue's DENV pace table (benchmarks/RESULTS.md, "DENV: every seed at the prescribed pace"):
# HSAC with the denv-rate config (the denv config with the spiking actor's decoders reading spike rates) and
# ASAC with the denv config (the cpu config at 60k steps; an ANN actor has no readout), seeds 1-5, in the
# folders benchmarks/denv_pace.py reads (runs/denv-hsac-denv-rate-sS, runs/denv-asac-denv-sS), then the pace
# table with Stable-Baselines3's SAC beside them at the same 60k steps (5 seeds, trained once and kept in
# runs/sb3-denv-60000steps). About 8 (ASAC), 14 (HSAC) and 13 (SB3) minutes of a core per run on this machine.
version: 1
name: denv-pace
out: runs
grid:
  - {env: [denv], algo: [hsac], seed: [1, 2, 3, 4, 5], config: [denv-rate]}
  - {env: [denv], algo: [asac], seed: [1, 2, 3, 4, 5], config: [denv]}
select: {enabled: true, every: 10000, episodes: 10, pace: true}
evaluate: {episodes: 10}
optimize: {enabled: false}
resources: {cpus: 1, memory_gb: 2}
report: {denv_pace: benchmarks/results/denv_pace.json, sb3_seeds: [1, 2, 3, 4, 5], sb3_steps: 60000, episodes: 10}
