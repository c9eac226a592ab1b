"""The docking station, in wings (ARCHITECTURE.md, "Wings of dock/"): :mod:`dock.train` (SAC and the run folder),
:mod:`dock.spttq` (the optimiser), :mod:`dock.image` (export, closed-loop runs, NIR), :mod:`dock.station` (the link's
dock side and the store; torch-free), :mod:`dock.finetune` (per-patient fine-tuning), :mod:`dock.report` and
:mod:`dock.cluster`; beside them the commands (:mod:`dock.cli`, each wing's ``cli``), :mod:`dock.cli_args`,
:mod:`dock.progress` and :mod:`dock.shipped`."""
