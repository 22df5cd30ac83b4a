# Dubins car of paper section VI-B with the turn-rate bound of the authors' code, |u| <= pi (the paper says
# |u| <= 1, see paper_dubins.yaml). With |u| <= 1 the smallest robust invariant disc around the POI needs a
# radius above 1 (a closed path of curvature <= 1 fits in no smaller disc), and on every grid a CPU affords the
# numerical R-CLVF keeps an SRCIS only for a >= ~2, where the SRCIS meets the obstacle box (its corner (3, 2) is
# 1.58 from the POI): no I_M exists and paper_dubins certifies nothing. With |u| <= pi the turning radius is
# 1/pi and the R-CLVF with a = 1.2 keeps its SRCIS on this grid (the paper's a = 0.8 erodes away under the
# scheme's dissipation before the run converges), so this variant shows the 3-D pipeline end to end.
name: paper_dubins_pi
description: "Dubins car with |u| <= pi (the authors' code): reach target 1 in [0, 5] s, target 2 in [5, 13] s, stabilize to (3.5, 3.5, any heading), avoid disc + box forever"
dynamics:
  system: dubins3d
  params: {speed: 1.0, control_bound: 3.141592653589793, disturbance_bound: 0.2}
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
rclvf_offset: 1.2
frame_dt: 0.1
grid: {lo: [-6.0, -6.0, -3.141592653589793], hi: [10.0, 10.0, 3.141592653589793], shape: [113, 113, 51]}
candidates: {lo: [-5.0, -5.0, -3.141592653589793], hi: [5.0, 5.0, 3.141592653589793], shape: [71, 71, 51]}
named_states:
  paper_success_a: {state: [-1.0, 5.0, 0.0], expected: success}
  paper_success_b: {state: [-2.7, -0.4, 1.9], expected: success}
