# NOT A REAL CHIP. Loihi's per-operation costs (see loihi.yaml, Davies et al. IEEE Micro 2018) with the
# precision limits lifted so that float32 images can be run for parity checks against the torch actor.
# Its latency and energy figures are what Loihi would cost for the same operation counts.
name: reference-fp32
description: Float32 reference device with Loihi's per-operation costs (not a real chip).
source: costs as loihi.yaml (Davies et al., IEEE Micro 38(1), 2018); limits are this project's
energy_pj:
  synaptic_op: 23.6
  neuron_update_active: 81.0
  neuron_update_inactive: 52.0
  input_op: 23.6
  time_step_sync: 0.0
time_ns:
  synaptic_op: 3.5
  neuron_update_active: 8.4
  neuron_update_inactive: 5.3
  input_op: 3.5
  time_step_sync: 465.0
static_power_mw: 0.0
limits:
  quantisations: [float32, int8]
  weight_bits: 32
  membrane_bits: 32
  decay_bits: 24
  max_neurons_per_layer: 65536
  max_fan_in: 65536
  max_time_steps: 256
  cores: 1024
  neurons_per_core: 1024
  synapse_bytes_per_core: 524288
