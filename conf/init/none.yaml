# Training starts from the SIREN initialisation: neural_ras.neural.options.InitOptions' defaults.
defaults:
  - base_init
  - _self_
