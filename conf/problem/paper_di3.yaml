# Double integrator, problem 3 (paper Fig. 4): problem 2 with a disturbance |d| <= 0.2 on x1'.
# The POI is no longer a stable equilibrium: the R-CLVF has a > 0 and a SRCIS {V <= 0}.
name: paper_di3
description: "Problem 2 with |d| <= 0.2 on x1' (POI not a stable equilibrium, a > 0)"
dynamics:
  system: double_integrator
  params: {control_bound: 1.0, disturbance_bound: 0.2}
targets:
  - {type: ball, center: [0.0, 0.0], radius: 0.5}
  - {type: ball, center: [-0.5, -1.0], radius: 0.5}
reach_times: [0.0, 1.0, 2.0]
obstacles: []
avoid_times: [0.0]
forever_obstacle: {type: ball, center: [0.0, 1.0], radius: 0.5}
poi: [0.0, 0.0]
norm_dims: [0, 1]
gamma: 0.2
hat_gamma: 0.1
rclvf_offset: null
frame_dt: 0.01
grid: {lo: [-2.0, -2.0], hi: [2.0, 2.0], shape: [401, 401]}
named_states:
  paper_success: {state: [-0.6, 0.6], expected: success}
  paper_fail_a: {state: [-0.96, 0.86], expected: failure}
  paper_fail_b: {state: [-0.49, 0.78], expected: failure}
