# Reach tubes: a one-sided hinge weight * mean(max(V - B, 0)^2) on upper bounds B of the value from `count`
# closed-loop rollouts of the network's HJ-optimal control (held for dt, RK4) started every `every` steps at
# the curriculum's tau_max; every point of a rollout is bounded by the rest of its path (neural/rollouts.py).
# weight, count, dt, every: neural_ras.neural.options.SupervisionOptions' defaults.
#   neural-ras-train experiment=paper_di1_reach_1 supervision=rollouts supervision.weight=0.5
defaults:
  - base_supervision
  - _self_
kind: rollouts
