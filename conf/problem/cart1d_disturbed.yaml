# 1D cart x' = x + u + d, |u| <= 1, |d| <= 0.3: a small disturbed problem with two targets (a second of
# reach time each, target 1 right of the origin, target 2 left of it). Robustly stabilizable on
# |x| < 0.7; the hand-over matters: from the right end of target 1 the worst disturbance keeps the
# cart from reaching target 2 in time, so a state that meets target 1 there fails, and where it meets
# it depends on the disturbance signal (robust mode's chained values, neural_ras.chaining, fix that).
name: cart1d_disturbed
description: "1D cart x' = x + u + d, |d| <= 0.3; reach |x - 0.3| <= 0.15 in [0, 0.5] s, then |x + 0.2| <= 0.15 in [0.5, 1.5] s, then stabilize to 0"
dynamics:
  system: cart1d
  params: {control_bound: 1.0, disturbance_bound: 0.3}
targets:
  - {type: ball, center: [0.3], radius: 0.15}
  - {type: ball, center: [-0.2], radius: 0.15}
reach_times: [0.0, 0.5, 1.5]
obstacles: []
avoid_times: [0.0]
forever_obstacle: null
poi: [0.0]
norm_dims: [0]
gamma: 0.5
hat_gamma: 0.3
rclvf_offset: null
frame_dt: 0.01
finish_horizon: 2.0
grid: {lo: [-2.0], hi: [2.0], shape: [401]}
