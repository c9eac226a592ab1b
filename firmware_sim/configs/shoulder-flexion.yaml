# Shoulder flexion from rest to 90° (the actor), controlled extension back to rest (the firmware), a pause.
name: shoulder-flexion
repetitions: 5
rest_s: 2.0
lower_s: 5.0
hold_s: 1.0
repetition_timeout_s: 20.0
homing_interval_us: 20000
