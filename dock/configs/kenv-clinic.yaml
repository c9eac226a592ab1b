# KENV on the patient population `clinic` (envs/populations/clinic.yaml): the `cpu` config with twice its steps
# (60k, 80 episodes of 750 steps: a population needs more episodes than one patient).
# A budget that trains on a 2-core CPU: smaller networks and fewer steps than the paper, the paper's
# SAC hyperparameters and spiking neuron otherwise (T = 16, β 1.0, V_th 2.0, fast sigmoid slope 10).
# Learning rates as the paper's experiments section uses them (actor 1e-4, critic 3e-4), not its appendix
# table (3e-4 / 1e-4): at this budget HSAC on DENV settles below the target with the table's rates and
# reaches it with these (benchmarks/RESULTS.md, training section).
# One run per core (torch_threads: 1) so two runs train side by side.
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
