# The same movement with short pauses and a quicker extension: for tests and demonstrations.
name: shoulder-flexion-quick
repetitions: 1
rest_s: 0.2
lower_s: 2.0
hold_s: 0.5
repetition_timeout_s: 12.0
homing_interval_us: 10000
