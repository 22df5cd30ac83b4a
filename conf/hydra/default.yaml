# Shared Hydra settings: every tool writes into its own `output_dir` (set by the tool's top config)
# and never changes the working directory.
run:
  dir: ${output_dir}
sweep:
  dir: ${output_dir}/multirun
  subdir: ${hydra.job.num}
job:
  chdir: false
