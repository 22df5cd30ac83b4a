# Residual-only training (the headline setting): neural_ras.neural.options.SupervisionOptions' defaults.
defaults:
  - base_supervision
  - _self_
