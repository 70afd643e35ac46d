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
