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
  # The 15 walls of the SCOTS v0.2 vehicle example, peer corners [x0, x1, y0, y1] on the
  # right. Each corner is moved 1e-6 m into its box: today a box marks the cells from
  # floor((a - lo) / h) to ceil((b - lo) / h) - 1 exactly, and 4.6 / 0.2 = 22.999999999999996
  # would mark one more column (500 cells instead of 367 at 0.2 m, 1625 instead of 1346 at
  # 0.1 m). The nudged boxes mark exactly the cells that overlap the peer's boxes with
  # positive area; they can go back to the peer's corners once box obstacles are marked
  # with a tolerance (issue 14).
  obstacles:
    - {x: [1.000001, 1.199999], y: [0.000001, 8.999999]}  # [1, 1.2, 0, 9]
    - {x: [2.200001, 2.399999], y: [0.000001, 4.999999]}  # [2.2, 2.4, 0, 5]
    - {x: [2.200001, 2.399999], y: [6.000001, 9.999999]}  # [2.2, 2.4, 6, 10]
    - {x: [3.400001, 3.599999], y: [0.000001, 8.999999]}  # [3.4, 3.6, 0, 9]
    - {x: [4.600001, 4.799999], y: [1.000001, 9.999999]}  # [4.6, 4.8, 1, 10]
    - {x: [5.800001, 5.999999], y: [0.000001, 5.999999]}  # [5.8, 6, 0, 6]
    - {x: [5.800001, 5.999999], y: [7.000001, 9.999999]}  # [5.8, 6, 7, 10]
    - {x: [7.000001, 7.199999], y: [1.000001, 9.999999]}  # [7, 7.2, 1, 10]
    - {x: [8.200001, 8.399999], y: [0.000001, 8.499999]}  # [8.2, 8.4, 0, 8.5]
    - {x: [8.400001, 9.299999], y: [8.300001, 8.499999]}  # [8.4, 9.3, 8.3, 8.5]
    - {x: [9.300001, 9.999999], y: [7.100001, 7.299999]}  # [9.3, 10, 7.1, 7.3]
    - {x: [8.400001, 9.299999], y: [5.900001, 6.099999]}  # [8.4, 9.3, 5.9, 6.1]
    - {x: [9.300001, 9.999999], y: [4.700001, 4.899999]}  # [9.3, 10, 4.7, 4.9]
    - {x: [8.400001, 9.299999], y: [3.500001, 3.699999]}  # [8.4, 9.3, 3.5, 3.7]
    - {x: [9.300001, 9.999999], y: [2.300001, 2.499999]}  # [9.3, 10, 2.3, 2.5]
  # One-cell regions (a region is one cell today): the start cell has the peer's start
  # point (0.6, 0.6) as its lower-left corner; the target cell holds the centre of the
  # peer's target box [9, 9.51] x [0, 0.51].
  regions:
    start: [6, 6]              # 0.6 <= x <= 0.7, 0.6 <= y <= 0.7
    target: [92, 2]            # 9.2 <= x <= 9.3, 0.2 <= y <= 0.3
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
  max_iterations: 3000              # about 3 per route step here; the default 500 is too small
  routes_per_pair: 1              # the route only: plan revision off (its k-shortest
                                  # paths take minutes on a route this long)
simulation: {seed: 0, cycles: 1, runs: 20}
