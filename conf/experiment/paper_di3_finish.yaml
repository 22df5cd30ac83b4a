# @package _global_
# Double integrator problem 3, robust mode's finish: entering I_M (the R-CLVF's sublevel set, with a margin) within finish_horizon after the last deadline,
# avoiding the forever obstacle and the grid's edge strip. Its target comes from the value it is chained to:
# give value_settings.chained_to=<folder> (a neural-ras-grid problem=paper_di3 mode=robust output_dir, or the
# runs folder of a value=robust training) and validate against the grid's chained value
# (validation.reference=file validation.path=<grid_dir>). The settings of paper_di3_reach_1.yaml.
defaults:
  - override /problem: paper_di3
value: finish
runtime:
  threads: 1
model:
  first_omega_0: 10.0
sampler:
  curriculum_steps: 2000
optim:
  lr: 3.0e-4
  lr_final: 1.0e-6
trainer:
  max_steps: 12000
  val_check_interval: 2000
validation:
  reference: file
