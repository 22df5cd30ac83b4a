"""The recipes behind the command-line tools: a composed config in, objects and files out.

Each module is one tool's work (:mod:`~neural_ras.workflows.grid`, :mod:`~neural_ras.workflows.train`,
:mod:`~neural_ras.workflows.ras`, :mod:`~neural_ras.workflows.verify`), callable from Python with a
config composed by Hydra (``hydra.compose``) exactly as the console scripts do; :mod:`neural_ras.cli`
only parses arguments, sets up logging and maps outcomes to exit codes. Nothing in the library
imports this floor.
"""
