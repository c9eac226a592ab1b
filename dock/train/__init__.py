"""Training the actors: SAC, networks, neurons, the LIF kernel, mixed precision, checkpoints, configs, the run folder, selection and evaluation."""
