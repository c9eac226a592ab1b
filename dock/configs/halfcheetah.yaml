# HalfCheetah-v5 on a 2-core CPU: the `mujoco` config's rates (CleanRL's SAC rates for MuJoCo) and the `cpu`
# config's spiking neuron. The runs of benchmarks/RESULTS.md trained 60k steps with it, then were continued to
# 100k with `neurehab train --resume RUN --steps 100000` (the MuJoCo section gives their wall time and load).
# Departures from CleanRL's sac_continuous_action.py on HalfCheetah: hidden 128-128 rather than 256-256 (an
# HSAC actor update at T = 16 costs ~4x per layer going 128 -> 256), batch 128 rather than 256, and 60k steps
# rather than 1M. learning_starts 5000 is CleanRL's. The buffer is a 60k ring (the last 60k steps once resumed).
total_steps: 60000
buffer_size: 60000
gamma: 0.99
tau: 0.005
batch_size: 128
learning_starts: 5000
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
