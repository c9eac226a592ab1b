# The paper's network on a 2-core CPU: the appendix table's actor and critics (512-512-384, T = 16, β 1.0,
# V_th 2.0, fast-sigmoid slope 10) with a budget this 2-core machine trains in under an hour (10k steps, batch 128, the
# experiments section's learning rates). One run per core (torch_threads: 1) so two runs train side by side;
# an HSAC run took about an hour and ASAC about 40 minutes here, sharing the cores (benchmarks/RESULTS.md).
total_steps: 20000
buffer_size: 20000
gamma: 0.99
tau: 0.005
batch_size: 128
learning_starts: 2000
policy_lr: 0.0001
q_lr: 0.0003
policy_frequency: 2
target_network_frequency: 3
alpha: 0.2
autotune: true
hidden: [512, 512, 384]
time_steps: 16
beta_init: 1.0
threshold_init: 2.0
surrogate_slope: 10.0
init_gain: 3.0
spike_matmul_bf16: true
ann_matmul_bf16: true
checkpoint_every: 5000
torch_threads: 1
