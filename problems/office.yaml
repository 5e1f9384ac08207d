# The office case study of the paper (Section VI), on the shared map
# ../shared/data/office_map.txt: 4 rooms, a central hallway, walls as cells,
# room 1 reachable only through room 2.
name: office
state:
  x: {range: [0, 33]}
  y: {range: [0, 20]}
  theta: {range: [-3.141592653589793, 3.141592653589793], periodic: true}
input:
  v: [-0.5, -0.25, 0, 0.25, 0.5]
  omega: [-0.3, -0.15, 0, 0.15, 0.3]
disturbance:
  d1: [-0.05, 0.05]
  d2: [-0.05, 0.05]
  d3: [-0.03, 0.03]
dynamics:
  x: v*cos(theta) + d1
  y: v*sin(theta) + d2
  theta: omega + d3
tau: 4          # = 1.2 * max(33/20, 20/12) / 0.5
workspace:
  dims: [x, y]
  cells: [20, 12]
  map: |
    .........#..........
    ....3....#....4.....
    .........#..........
    .........#..........
    ######.#########.###
    ....................
    ....................
    ############.#######
    .........#..........
    ....................
    ....1....#....2.....
    .........#..........
spec:
  formula: "G F p2 & G F p4 & F p3 & (!p3 U p4)"
  start: p1
  transitions: all
  exclude: [[p1, p3], [p1, p4]]
  beta: 10      # suffix weight; P-MAS-TG's default, which the paper used. With beta = 1
                # the optimum is p1 (p2 p4 p3)^w (cost 70 < 104), see README.
synthesis:
  initial_split: {theta: 4}
  split: all
  valid_set: projection
  reorient: {input: {v: 0}, disturbance: {d1: 0, d2: 0}}
  max_iterations: 500
simulation: {seed: 0, cycles: 2, runs: 100}
