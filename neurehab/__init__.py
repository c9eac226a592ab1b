"""NeuRehab command line: a thin dispatcher over the project's packages.

The parts (``envs``, ``dock``, ``neuromorphic_coproc``, ``rtos``, ``firmware_sim``) stay importable and
usable without this package; it only wires their command-line entry points together.
"""

__version__ = "0.1.0"
