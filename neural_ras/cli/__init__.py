"""Command-line entry points: argument parsing (Hydra or argparse), logging and exit codes only; the
work is in :mod:`neural_ras.workflows`. Nothing imports this package."""
