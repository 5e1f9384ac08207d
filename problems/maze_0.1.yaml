name: maze_0.1
state:
  x: {range: [0, 10]}
  y: {range: [0, 10]}
  theta: {range: [-3.141592653589793, 3.141592653589793], periodic: true}
input:
  v: [-1, -0.5, 0, 0.5, 1]
  omega: [-1, -0.5, 0, 0.5, 1]
disturbance:                    # the office's disturbance
  d1: [-0.05, 0.05]
  d2: [-0.05, 0.05]
  d3: [-0.03, 0.03]
dynamics:                       # the office's disturbed unicycle
  x: v*cos(theta) + d1
  y: v*sin(theta) + d2
  theta: omega + d3
tau: 0.12      # = 1.2 * cell / v_max = 1.2 * 0.1 / 1, as in the office
workspace:
  dims: [x, y]
  cells: [100, 100]            # 0.1 m cells
  # The 15 walls of the SCOTS v0.2 vehicle example, the peer's corners as they are: a box
  # marks the cells it overlaps with positive area beyond a tolerance of 1e-6 cell edges,
  # so 4.6 / 0.2 = 22.999999999999996 marks no extra column.
  obstacles:
    - {x: [1, 1.2], y: [0, 9]}
    - {x: [2.2, 2.4], y: [0, 5]}
    - {x: [2.2, 2.4], y: [6, 10]}
    - {x: [3.4, 3.6], y: [0, 9]}
    - {x: [4.6, 4.8], y: [1, 10]}
    - {x: [5.8, 6], y: [0, 6]}
    - {x: [5.8, 6], y: [7, 10]}
    - {x: [7, 7.2], y: [1, 10]}
    - {x: [8.2, 8.4], y: [0, 8.5]}
    - {x: [8.4, 9.3], y: [8.3, 8.5]}
    - {x: [9.3, 10], y: [7.1, 7.3]}
    - {x: [8.4, 9.3], y: [5.9, 6.1]}
    - {x: [9.3, 10], y: [4.7, 4.9]}
    - {x: [8.4, 9.3], y: [3.5, 3.7]}
    - {x: [9.3, 10], y: [2.3, 2.5]}
  # The peer's start point (0.6, 0.6) and target box [9, 9.51] x [0, 0.51], as regions of
  # cells. A box region takes every cell it overlaps beyond the obstacle tolerance, so the
  # target is written on cell facets: the cells inside the peer's box, as SCOTS counts its
  # target. The start is the box of cells around the peer's start point: the controller
  # must work from anywhere in it.
  regions:
    start: {x: [0.4, 0.8], y: [0.4, 0.8]}     # 4 x 4 cells
    target: {x: [9, 9.5], y: [0, 0.5]}   # 5 x 5 cells
spec:
  formula: "F target"          # plans start (target)^w: the terminal stay keeps the robot there
  start: start
synthesis:
  initial_split: {theta: 4}
  split: all
  valid_set: projection
  reorient: {input: {v: 0}, disturbance: {d1: 0, d2: 0}}
simulation: {seed: 0, cycles: 1, runs: 20}
