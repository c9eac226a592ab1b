# The patients one device serves in a clinic (envs.population): every profile kind, equally often, with
# ranges a therapist would recognise. Weak to strong effort (0 to 6 N·m of the 22.3 N·m the arm needs held
# horizontal); oscillating effort of 1-4 N·m at 0.1-0.6 Hz; fatigue from fast (8 s) to slow (90 s) with 0-50 %
# left, met anywhere in the first minute of a session; a resisted arc of 0.3-0.8 rad starting anywhere from
# 0.1 to 1.2 rad with 2-7 N·m at its peak; Hill's ω_max 0.8-2.0 rad/s; per-repetition jitter 10-30 %.
kind: population
weights: {constant: 1.0, sinusoidal: 1.0, fatigue: 1.0, resistance: 1.0}
effort_nm: [0.0, 6.0]
amplitude_nm: [1.0, 4.0]
frequency_hz: [0.1, 0.6]
fatigue_time_s: [8.0, 90.0]
fatigue_floor: [0.0, 0.5]
session_offset_s: [0.0, 60.0]
resistance_nm: [2.0, 7.0]
arc_start_rad: [0.1, 1.2]
arc_width_rad: [0.3, 0.8]
arc_end_max_rad: 1.55
omega_max_rad_s: [0.8, 2.0]
jitter: [0.1, 0.3]
