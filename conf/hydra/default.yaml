# Shared Hydra settings: every tool writes into its own `output_dir` (set by the tool's top config)
# and never changes the working directory. Hydra itself writes nothing there: the tool writes the
# composed config (.hydra/config.yaml, hydra.yaml, overrides.yaml) and opens its log file only once
# its checks pass and the folder is its own (neural_ras/cli/outputs.py), so a refused run writes nothing
# and two runs into one folder never mix their files.
run:
  dir: ${output_dir}
sweep:
  dir: ${output_dir}/multirun
  subdir: ${hydra.job.num}
job:
  chdir: false
output_subdir: null
