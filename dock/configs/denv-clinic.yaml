# The patient population `clinic` (envs/populations/clinic.yaml): each episode draws a patient. Else the `denv` config.
# DENV on a 2-core CPU: the `cpu` config with twice its steps (60k). At 30k steps the cpu config's DENV runs
# were still improving steeply (training returns of HSAC seed 1: -450 at 24k, -157 at 29k steps) and their
# deterministic policies lagged the prescribed reference in the slow final approach, so single episodes
# arrived outside the pace tolerance (benchmarks/RESULTS.md, DENV pace section). Everything else is `cpu`'s.
total_steps: 60000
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
patient: clinic
