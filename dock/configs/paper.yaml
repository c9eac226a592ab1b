# The paper's appendix tables, unchanged. Meant for --device cuda: at these sizes a 2-core CPU manages
# roughly 10-30 environment steps per second (see benchmarks/RESULTS.md).
total_steps: 500000
buffer_size: 50000
gamma: 0.99
tau: 0.005
batch_size: 256
learning_starts: 5000
policy_lr: 0.0003
q_lr: 0.0001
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
checkpoint_every: 10000
