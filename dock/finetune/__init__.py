"""Per-patient fine-tuning: the device job, the training, the patient fit and the critic fit."""
