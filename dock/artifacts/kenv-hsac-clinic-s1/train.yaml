# The exact training config of this artefact (the 'train' section of config.yaml).
total_steps: 100000
buffer_size: 60000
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
hidden:
- 128
- 128
time_steps: 16
beta_init: 1.0
threshold_init: 2.0
surrogate_slope: 10.0
readout: last
init_gain: 3.0
spike_matmul_bf16: true
ann_matmul_bf16: true
patient: clinic
checkpoint_every: 5000
torch_threads: 1
