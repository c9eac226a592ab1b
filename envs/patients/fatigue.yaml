# Effort that fades over a session of repetitions (time constant 30 s of exercise, 20 % left at the end).
kind: fatigue
effort_nm: 6.0
fatigue_time_s: 30.0
fatigue_floor: 0.2
jitter: 0.25
