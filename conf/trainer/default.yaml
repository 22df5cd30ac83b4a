# Lightning Trainer arguments. inference_mode must stay false: validation needs autograd for dV/dx.
_target_: lightning.pytorch.Trainer
default_root_dir: ${output_dir}
max_steps: 2000
accelerator: cpu
devices: 1
precision: 32
inference_mode: false
val_check_interval: 250      # steps (the training stream is endless, so no epochs)
check_val_every_n_epoch: null
log_every_n_steps: 25
gradient_clip_val: null
enable_progress_bar: true
enable_model_summary: false
num_sanity_val_steps: 0
deterministic: false
