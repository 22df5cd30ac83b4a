# 4-D Dubins car with speed as a state (OptimizedDP's DubinsCar4D): x' = v cos(theta), y' = v sin(theta),
# theta' = u1, v' = u2 + d, |u1|, |u2| <= 1, |d| <= 0.25 on the acceleration. The car can stop (|u2| = 1 beats
# the disturbance), so it can wait inside a target for its deadline and stabilize at rest, which a
# constant-speed Dubins car (paper_dubins_pi) cannot.
#
# The task: from the candidates, be in target 1 (the disc of radius 1 at (-2, 1.5)) at some time in [0, 4] s
# and in target 2 (radius 1 at (2, 1.5)) in [4, 10] s, avoid the disc of radius 0.8 at (0, 1.5) between them
# for all time (the path from target 1 to target 2 goes round it), then stop at (2, -0.5) (v = 0, any heading).
# Robust mode (the default: the problem has a disturbance) asks to be in each target at its deadline, which the
# car meets by braking inside it. The 4 s of the first window make the set neither empty nor trivial: a car
# that starts 5-6 m from target 1 or facing and driving away from it cannot get there at the effective
# acceleration 1 - 0.1 (control reserve) - 0.25 (disturbance) = 0.65; the 6 s of the second window and the 5 s
# of the finish (finish_horizon) leave room to go round the obstacle and to brake into I_M.
name: dubins4d
description: "4-D Dubins car (x, y, heading, speed), |u| <= 1, |d| <= 0.25 on the acceleration: reach target 1 in [0, 4] s, target 2 in [4, 10] s, stop at (2, -0.5) (v = 0, any heading), avoid a disc forever"
dynamics:
  system: dubins4d
  params: {turn_rate_bound: 1.0, acceleration_bound: 1.0, disturbance_bound: 0.25}
targets:
  - {type: cylinder, center: [-2.0, 1.5], radius: 1.0, dims: [0, 1]}
  - {type: cylinder, center: [2.0, 1.5], radius: 1.0, dims: [0, 1]}
reach_times: [0.0, 4.0, 10.0]
obstacles: []
avoid_times: [0.0]
forever_obstacle: {type: cylinder, center: [0.0, 1.5], radius: 0.8, dims: [0, 1]}
# Stabilize at rest: the R-CLVF's h = ||(x - 2, y + 0.5, v)|| - a over x, y and v (norm_dims; the heading is
# free). The POI is 2 m from the x edge, 2 m from the obstacle and 1 m in speed from the lower v edge, which
# binds I_M's level (the smallest R-CLVF value on the obstacle and the grid's edge).
poi: [2.0, -0.5, 0.0, 0.0]
norm_dims: [0, 1, 3]
gamma: 0.2
hat_gamma: 0.1
# a = 0.8: on the default grid the gamma = 0 value's minimum is 0.28 (a car held near the POI still drifts
# that far from it in the numerical value), and the 2-cell offset margin of the computed offset (0.53) gives
# 0.81. A smaller a erodes the SRCIS away under the scheme's dissipation; a >= 1 lets the SRCIS
# {V <= 0} reach the lower v edge (v = -1), where I_M is empty. Given here, the offset pass is not solved.
rclvf_offset: 0.8
# The frames are 0.05 s apart, and so is robust mode's held step (frame_dt / k: a 0.05 s step moves a state
# under 0.4 cells along every dimension, so k = 1). The held-step margin kappa of chain_1 (convex kinks of its
# max with the next window's value, the speed bound 2 m/s of the v box along x and y) is large against what
# the controls can change: at the candidates inside chain_1's zero sublevel set at t = 0 its median is
# 2.4 /s with a 0.1 s step (first-order part 1.0, second-order part 1.4) against a median control authority
# |dV/dtheta| + |dV/dv| of 0.25 /s, and the step's budget delta * kappa = 0.24 is as deep as the set's median
# value (-0.25), so with frame_dt 0.1 the ACS is empty at t = 0 for half of those candidates and for the rest
# within the first window: nothing is certified. The second-order part shrinks with the step (0.66 at
# 0.05 s, delta * kappa = 0.08).
frame_dt: 0.05
# The values' grid: x, y in [-4, 4] (31 nodes, 0.27 m), heading periodic (21 nodes), speed v in [-1, 2]
# (16 nodes, 0.2 m/s; v = 0 a node). The v box is a speed limit the values impose: near its faces the values
# rest on the solver's ghost-cell extrapolation, not on the dynamics, so robust mode's chained and finish
# values avoid a 2-cell strip along every non-periodic face (v in [-1, -0.6] and [1.6, 2], and 0.53 m along
# the x, y edges) and a trajectory that leaves the box fails (LEFT_GRID); reversing to -0.6 m/s is allowed, and
# the lower face sits 1 m/s below the POI's v = 0 so that the R-CLVF's SRCIS stays clear of it. 323k nodes:
# the R-CLVF (3300 steps to the solver's max_horizon of 100 s) takes most of neural-ras-grid's time.
grid: {lo: [-4.0, -4.0, -3.141592653589793, -1.0], hi: [4.0, 4.0, 3.141592653589793, 2.0], shape: [31, 31, 21, 16]}
# Algorithm 1's candidates: x, y in [-3.5, 3.5] (15 nodes, 0.5 m), 8 headings, starting speeds 0, 0.5, 1,
# 1.5 m/s: 7200 states, so that the falsification gate's re-runs of the accepted states stay minutes.
candidates: {lo: [-3.5, -3.5, -3.141592653589793, 0.0], hi: [3.5, 3.5, 3.141592653589793, 1.5], shape: [15, 15, 8, 4]}
