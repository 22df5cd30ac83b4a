# Data-parallel training: every rank samples its own collocation points (seeded by rank and step).
#   neural-ras-train trainer=ddp trainer.devices=4            # CPU ranks use gloo, GPU ranks nccl
defaults:
  - default
strategy: ddp
devices: 2
