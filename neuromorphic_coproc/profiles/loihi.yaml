# Intel Loihi (first generation), per-operation costs as published before silicon measurements in
#   M. Davies et al., "Loihi: A Neuromorphic Manycore Processor with On-Chip Learning",
#   IEEE Micro 38(1):82-99, Jan/Feb 2018, doi:10.1109/MM.2018.112130359 (table of pre-silicon
#   energy and timing figures, 14 nm, nominal 0.75 V).
# Every figure below marked [Davies 2018] is taken from that table; the others are this project's
# assumptions and say so. Units: energy in picojoules, time in nanoseconds, power in milliwatts.
name: loihi
description: Intel Loihi, Davies et al. IEEE Micro 2018 pre-silicon figures; int8 images only.
source: Davies et al., IEEE Micro 38(1), 2018, doi:10.1109/MM.2018.112130359
energy_pj:
  synaptic_op: 23.6             # [Davies 2018] energy per synaptic spike operation
  neuron_update_active: 81.0    # [Davies 2018] energy per neuron update, active
  neuron_update_inactive: 52.0  # [Davies 2018] energy per neuron update, inactive
  input_op: 23.6                # assumption: a graded input operation (layer 1) costs a synaptic op
  time_step_sync: 0.0           # assumption: not separately published; folded into the updates
time_ns:
  synaptic_op: 3.5              # [Davies 2018] time per synaptic spike operation
  neuron_update_active: 8.4     # [Davies 2018] time per neuron update, active
  neuron_update_inactive: 5.3   # [Davies 2018] time per neuron update, inactive
  input_op: 3.5                 # assumption: as a synaptic op
  time_step_sync: 465.0         # [Davies 2018] barrier synchronisation 113-465 ns; the upper bound is used
static_power_mw: 0.0            # assumption: not given in Davies 2018; energy counts dynamic work only
limits:
  quantisations: [int8]
  weight_bits: 8                # Loihi stores synaptic weights in at most 8 bits (+ sign mode)
  membrane_bits: 24             # Loihi compartment state is 24-bit
  decay_bits: 12                # Loihi decay constants are 12-bit fractions
  max_neurons_per_layer: 16384  # assumption: this project's mapping limit (16 cores' worth)
  max_fan_in: 4096              # assumption: this project's mapping limit
  max_time_steps: 64            # assumption: this project's limit on T
  cores: 128                    # 128 neuromorphic cores per chip
  neurons_per_core: 1024        # 1,024 compartments per core
  synapse_bytes_per_core: 131072  # 16 MB of synaptic memory over 128 cores
