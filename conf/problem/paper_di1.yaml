# Double integrator, problem 1 (paper section VI-A, Fig. 2): one target, one obstacle avoided forever.
name: paper_di1
description: "Double integrator: reach ||x|| <= 0.5 in [0, 1] s, stabilize to 0, avoid ||x - (0, 1)|| <= 0.5 forever"
dynamics:
  system: double_integrator
  params: {control_bound: 1.0, disturbance_bound: 0.0}
targets:
  - {type: ball, center: [0.0, 0.0], radius: 0.5}
reach_times: [0.0, 1.0]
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
  paper_success: {state: [-1.0, 1.0], expected: success}
