# The paper's three-link planar arm (Eq. 39-44), numbers as in shared/DESIGN.md §3.
# Schema: models/README.md. Regenerate: cargo xtask codegen three_link_planar
name: three_link_planar
description: >-
  Three-link planar arm of the paper (Eq. 39-44): endpoint (px, py) and absolute link
  angles as states, joint angular velocities as inputs.
sample_period: 0.1          # delta [s]
horizon: 30                 # N = T / delta with T = 3 s
parameters:
  L1: sqrt(5)               # link lengths [m]
  L2: sqrt(5)
  L3: sqrt(10)
states: [px, py, theta1, theta2, theta3]
inputs: [omega1, omega2, omega3]
bounds:
  state:
    # The paper bounds only the angles (Eq. 44); px, py get the reach L1 + L2 + L3, which
    # every configuration satisfies, so that the certified-bound box is compact.
    min: [-(L1 + L2 + L3), -(L1 + L2 + L3), pi/2, 0, 0]
    max: [L1 + L2 + L3, L1 + L2 + L3, pi, pi, pi/2]
  input:
    min: [-pi/16, -pi/16, -pi/16]
    max: [pi/16, pi/16, pi/16]
weights:
  state: [0.1, 0.1, free, free, free]   # Q on the endpoint only; joint angles are free
  input: [0.01, 0.01, 0.01]             # R = 0.01 I
disturbance_bound: 0.2                  # eta: ||e(t)|| <= 0.2
endpoint:
  states: [px, py]
# theta0 of Eq. 43; p0 = FK(theta0) = (0, 4) (the paper's Eq. 43 prints (-1, 4), which
# contradicts its own angles), so px, py are filled in from endpoint(x0).
initial_state:
  - endpoint
  - endpoint
  - pi/2 + asin(2/sqrt(5))
  - pi/2 + asin(1/sqrt(5))
  - asin(1/sqrt(10))
