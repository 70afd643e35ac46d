# A pendulum on a cart (acados' pendulum_on_cart example, its equations and numbers):
# unstable and underactuated. Schema: models/README.md. Regenerate: cargo xtask codegen cart_pole
name: cart_pole
description: >-
  Pendulum on a cart, pushed by a horizontal force: cart position p, pole angle theta from
  upright (positive: the tip to the left), their rates v and omega; input the force F.
sample_period: 0.05         # [s]
horizon: 40                 # 2 s
parameters:
  m_cart: 1.0               # [kg] (acados' M)
  m_pole: 0.1               # [kg] (acados' m)
  l: 0.8                    # [m] pole length to its mass
  g: 9.81                   # [m/s^2]
  # A soft limit on the cart's position (model.py's path_constraints), online: at the
  # track's ends unless a task moves it in.
  p_max: {value: 2, online: [0.2, 2]}
constraints:
  cart_right: {soft: {l1: 1000, l2: 100}}
  cart_left: {soft: {l1: 1000, l2: 100}}
states: [p, theta, v, omega]
inputs: [F]
bounds:
  state:
    # The track is +-2 m; the pole may swing all the way round once either way (hanging,
    # theta = pi, is inside the box: a bound there would cut every swing-up in half); rates
    # the cart and pole reach when balancing and swinging up, so that the certified bounds
    # have a box.
    min: [-2, -2*pi, -5, -10]
    max: [2, 2*pi, 5, 10]
  input:
    min: [-20]              # [N]
    max: [20]
weights:
  state: [1, 10, 0.1, 0.1]
  input: [0.01]
disturbance_bound: 0.01     # [m/s, rad/s, m/s^2, rad/s^2]
initial_state: [0, 0.2, 0, 0]   # the pole 0.2 rad from upright, at rest
tasks:
  upright:
    description: balance the pole upright over the track's centre
    goal: {p: 0, theta: 0}
    duration: 4
  swing_up:
    # From hanging, 0.14 rad off: from exactly theta = pi (the symmetric start) the first
    # plans of every controller stay at that saddle until rounding breaks the symmetry.
    description: swing the pole up from hanging and balance it over the track's centre
    goal: {p: 0, theta: 0}
    start: {theta: 3.0}
    duration: 8
  shuttle:
    description: move the cart 1 m along the track and back with the pole kept upright (shuttle.csv)
    reference: shuttle.csv
    duration: 9
  shuttle_soft:
    description: the shuttle with the cart softly kept within 0.8 m of the centre (the reference goes to 1 m)
    reference: shuttle.csv
    parameters: {p_max: 0.8}
    duration: 9
