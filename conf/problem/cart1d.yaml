# 1D cart x' = x + u, |u| <= 1: the paper's running example (Fig. 1), with a target |x| <= 0.5 in [0, 1].
name: cart1d
description: "1D cart x' = x + u; reach |x| <= 0.5 within [0, 1] s, then stabilize to 0"
dynamics:
  system: cart1d
  params: {control_bound: 1.0}
targets:
  - {type: ball, center: [0.0], radius: 0.5}
reach_times: [0.0, 1.0]
obstacles: []
avoid_times: [0.0]
forever_obstacle: null
poi: [0.0]
norm_dims: [0]
gamma: 0.5
hat_gamma: 0.3
rclvf_offset: null
frame_dt: 0.01
grid: {lo: [-2.0], hi: [2.0], shape: [401]}
named_states:
  inner: {state: [0.8], expected: success}
