"""Hydra configs shipped with neural_ras (the top-level conf/ folder, installed as neural_ras.conf)."""
