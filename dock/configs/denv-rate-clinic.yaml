# The patient population `clinic` (envs/populations/clinic.yaml): each episode draws a patient. Else the `denv-rate` config.
# DENV with the spiking actor's decoders reading spike rates (`readout: rate`), else the `denv` config. With
# the paper's readout (the last hidden layer's spikes at the final time step) the HSAC actors' torque moved by
# up to 0.39·τ_max from one 50 ms RL step to the next, and 3 of 5 seeds exceeded the pace's speed limit
# (benchmarks/RESULTS.md, DENV pace). The rate moves by W_i/T per spike, not W_i. ANN actors ignore the key.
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
readout: rate
patient: clinic
