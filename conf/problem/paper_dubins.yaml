# Dubins car (paper section VI-B, Fig. 5), with u in [-1, 1] as the paper says (the authors' code used [-pi, pi]).
# The solver grid extends past the paper's [-5, 5]^2 so that the 8 s reach set of target 2 does not lean on the
# domain edge; the candidates are the paper's 71 x 71 x 51 states on [-5, 5]^2 x [-pi, pi).
name: paper_dubins
description: "Dubins car: reach target 1 in [0, 5] s, target 2 in [5, 13] s, stabilize to (3.5, 3.5, any heading), avoid disc + box forever"
dynamics:
  system: dubins3d
  params: {speed: 1.0, control_bound: 1.0, disturbance_bound: 0.2}
targets:
  - {type: cylinder, center: [0.0, 3.0], radius: 1.0, dims: [0, 1]}
  - {type: cylinder, center: [3.5, 3.5], radius: 1.0, dims: [0, 1]}
reach_times: [0.0, 5.0, 13.0]
obstacles: []
avoid_times: [0.0]
forever_obstacle:
  type: union
  sets:
    - {type: cylinder, center: [-2.0, -2.0], radius: 1.0, dims: [0, 1]}
    - {type: box, lo: [-1.0, -1.0], hi: [3.0, 2.0], dims: [0, 1]}
poi: [3.5, 3.5, 0.0]
norm_dims: [0, 1]
gamma: 0.2
hat_gamma: 0.1
rclvf_offset: null
frame_dt: 0.1
grid: {lo: [-6.0, -6.0, -3.141592653589793], hi: [10.0, 10.0, 3.141592653589793], shape: [113, 113, 51]}
candidates: {lo: [-5.0, -5.0, -3.141592653589793], hi: [5.0, 5.0, 3.141592653589793], shape: [71, 71, 51]}
named_states:
  paper_success_a: {state: [-1.0, 5.0, 0.0], expected: success}
  paper_success_b: {state: [-2.7, -0.4, 1.9], expected: success}
