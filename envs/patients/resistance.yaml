# A patient who pushes against the motion over a painful arc (0.6 to 1.1 rad), weakly helping elsewhere.
kind: resistance
effort_nm: 2.0
resistance_nm: 6.0
resistance_start_rad: 0.6
resistance_end_rad: 1.1
jitter: 0.25
