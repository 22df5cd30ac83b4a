# Checkpoints live in <output_dir>/checkpoints next to the resolved config.yaml.
last:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${output_dir}/checkpoints
  filename: last
  every_n_train_steps: ${trainer.val_check_interval}
  save_top_k: 1
  monitor: null
  enable_version_counter: false
best:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${output_dir}/checkpoints
  filename: best
  monitor: ${validation.monitor}
  mode: ${validation.monitor_mode}
  save_top_k: 1
  save_on_train_epoch_end: false
  enable_version_counter: false
divergence:
  _target_: neural_ras.neural.callbacks.DivergenceGuard
  max_ratio: 1.0e4
  warmup_steps: 50
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
