# Root of every output folder; override with `paths.output_root=...` or the NEURAL_RAS_OUTPUT variable.
output_root: ${oc.env:NEURAL_RAS_OUTPUT,outputs}
