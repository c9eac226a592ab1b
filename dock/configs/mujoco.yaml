# Gymnasium's MuJoCo tasks on a 2-core CPU (InvertedPendulum-v5; HalfCheetah-v5: dock/configs/halfcheetah.yaml).
# The `cpu` config's spiking neuron (T = 16, β 1.0, V_th 2.0, fast-sigmoid slope 10) and batch 128, with
# CleanRL's SAC rates for MuJoCo and a MuJoCo budget. Why each departure from `cpu`:
# - actor lr 3e-4, critic (and α) lr 1e-3, target critics updated every step (CleanRL's
#   sac_continuous_action.py defaults): with `cpu`'s 1e-4 / 3e-4 and a Polyak step every 3rd step, ASAC seed 1
#   balanced the pole but let the cart drift into the end of the rail, 70.3 deterministic return at 20k steps
#   (training returns flat at 60-100 from 3k to 20k); with these rates the same seed trained 1000-step episodes
#   from 12k steps and returned 1000.0 ± 0.0 deterministic at 15k (10 episodes).
# - hidden 128-128, not the 256-256 that CleanRL's and SB3's SAC use on MuJoCo: an HSAC actor update at
#   T = 16 costs ~4x per layer going 128 -> 256, and these runs share 2 cores with other training; the
#   same widths as `cpu` also keep the figures comparable with KENV/DENV. InvertedPendulum (4-d observation,
#   1-d action) needs no more. For HalfCheetah a 256-256 override would be the published setting.
# - total_steps 20000: SAC balances InvertedPendulum (return 1000 = 1000 steps upright) well inside 20k steps;
#   the buffer holds the whole run.
# - learning_starts 1000: early InvertedPendulum episodes last ~5-30 steps, so 1000 random steps are already
#   dozens of episodes; the 2000 of `cpu` (KENV/DENV episodes of 200+ steps) would be a tenth of the budget.
# HalfCheetah-v5 was trained with dock/configs/halfcheetah.yaml (these rates, 5000 random steps first, a 60k
# buffer); its figures are in benchmarks/RESULTS.md, MuJoCo section.
# One run per core (torch_threads: 1).
total_steps: 20000
buffer_size: 20000
gamma: 0.99
tau: 0.005
batch_size: 128
learning_starts: 1000
policy_lr: 0.0003
q_lr: 0.001
policy_frequency: 2
target_network_frequency: 1
alpha: 0.2
autotune: true
hidden: [128, 128]
time_steps: 16
beta_init: 1.0
threshold_init: 2.0
surrogate_slope: 10.0
init_gain: 3.0
spike_matmul_bf16: true
ann_matmul_bf16: true
checkpoint_every: 5000
torch_threads: 1
