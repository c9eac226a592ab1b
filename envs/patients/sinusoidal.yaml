# Effort that comes and goes (attention, breathing, tremor at a slow rate).
kind: sinusoidal
effort_nm: 3.0
amplitude_nm: 3.0
frequency_hz: 0.25
jitter: 0.25
