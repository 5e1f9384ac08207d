name: maze_0.2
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
tau: 0.24      # = 1.2 * cell / v_max = 1.2 * 0.2 / 1, as in the office
workspace:
  dims: [x, y]
  cells: [50, 50]            # 0.2 m cells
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
  # The peer's target box, as the peer writes it: the cells it overlaps with positive area
  # (a box region; x from 9 to 9.6 and y from 0 to 0.6: 3 x 3 cells). The peer starts at the
  # point (0.6, 0.6), a corner of four cells: the start region is the one cell that has it
  # as its lower-left corner.
  regions:
    start: [3, 3]        # 0.6 <= x <= 0.8, 0.6 <= y <= 0.8
    target: {x: [9, 9.5], y: [0, 0.5]}
spec:
  # Reach the target and stay there. 'transitions: all' would plan the round trip
  # start (target start)^w today (issue 14), so the edges are listed: the one route
  # start -> target, then a stay at the target.
  formula: "F target"
  start: start
  transitions: [[start, target], [target, target]]
  directed: true
synthesis:
  initial_split: {theta: 4}
  split: all
  valid_set: projection
  reorient: {input: {v: 0}, disturbance: {d1: 0, d2: 0}}
  max_iterations: 1500              # about 3 per route step here; the default 500 is too small
  routes_per_pair: 1              # the route only: plan revision off (its k-shortest
                                  # paths take minutes on a route this long)
simulation: {seed: 0, cycles: 1, runs: 20}
