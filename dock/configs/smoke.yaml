# Seconds, for tests: tiny networks and budget. Not meant to learn anything.
total_steps: 400
buffer_size: 1000
batch_size: 32
learning_starts: 100
hidden: [32, 32]
time_steps: 4
checkpoint_every: 200
torch_threads: 1
