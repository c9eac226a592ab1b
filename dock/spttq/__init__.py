"""The SPTTQ optimiser: the sweep, its rules, early exit, pricing, plots, the budget file and the `neurehab optimize` command."""
