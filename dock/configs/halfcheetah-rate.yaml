# HalfCheetah-v5 with the spiking actor's decoders reading spike rates (`readout: rate`), else the `halfcheetah`
# config (its schedule too: 60k steps, then `neurehab train --resume RUN --steps 100000`, and on to 200k). With
# the paper's readout (the last hidden layer's spikes at the final time step) HSAC reached 0.60-0.75 of ASAC's
# return at the same steps (benchmarks/RESULTS.md, MuJoCo section). ANN actors ignore the key.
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
readout: rate
