# A patient who steadily carries part of their arm's weight.
kind: constant
effort_nm: 4.0
jitter: 0.25
