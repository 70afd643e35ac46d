# A unicycle (differential-drive robot): nonholonomic, no drift.
# Schema: models/README.md. Regenerate: cargo xtask codegen unicycle
name: unicycle
description: >-
  Unicycle / differential-drive robot: position (x, y) and heading theta, driven by its
  forward speed v and turn rate omega; it cannot move sideways.
sample_period: 0.1          # [s]
horizon: 30                 # 3 s
states: [x, y, theta]
inputs: [v, omega]
parameters:
  radius: 0.3               # [m] of the keep-out disc
  # Its centre, online: away from the floor's used part unless a task sets it.
  cx: {value: -2.5, online: [-3, 3]}
  cy: {value: 2.5, online: [-3, 3]}
constraints:
  obstacle: hard            # path_constraints of model.py: outside the disc
bounds:
  state:
    min: [-3, -3, -pi]      # a 6 m x 6 m floor; the heading within one turn
    max: [3, 3, pi]
  input:
    min: [-1, -1.5]         # [m/s, rad/s]
    max: [1, 1.5]
weights:
  state: [10, 10, 0.5]
  input: [0.01, 0.01]
disturbance_bound: 0.01     # [m/s, rad/s]
initial_state: [0, 0, 0]
tasks:
  park:
    description: park at (2, 1) facing +x, 2.2 m away (it cannot move sideways)
    goal: {x: 2, y: 1, theta: 0}
    duration: 6
  avoid:
    description: park at (2, 1) past a disc of radius 0.3 at (1, 0.5), on the straight way
    goal: {x: 2, y: 1, theta: 0}
    parameters: {cx: 1.0, cy: 0.5}
    duration: 8
  avoid_moving:
    description: park at (2, 1) while the disc crosses the way at 0.5 m/s (crossing.csv)
    goal: {x: 2, y: 1, theta: 0}
    parameters: crossing.csv
    duration: 8
