name: case-I-A
description: >-
  Case study I-A: a cluttered cell of closely spaced 0.1 m cubes (stands, stacks and scattered cubes around the TSLs); four TSLs, position only.
base: {position: [0, 0, 0], rpy_deg: [0, 0, 0]}
tolerance: {position: 0.005, angle_deg: 3.0}
safety_margin: 0.01
payload_kg: 0.0
floor: true
conventional_only: false
tsls:
  - {position: [0.1, 0.6, 0.5]}  # TSL 1
  - {position: [0.4, 0.6, 0.4]}  # TSL 2
  - {position: [0.6, -0.1, 0.3]}  # TSL 3
  - {position: [0.4, -0.2, 0.1]}  # TSL 4
obstacles:
  # stand under TSL 1 (top at z 0.40) and a cube behind it
  - {type: box, center: [0.1, 0.6, 0.05], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.1, 0.6, 0.15], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.1, 0.6, 0.25], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.1, 0.6, 0.35], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.1, 0.75, 0.55], size: [0.1, 0.1, 0.1]}
  # stand under TSL 2 (top at z 0.30) and a cube beside it
  - {type: box, center: [0.4, 0.6, 0.05], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.4, 0.6, 0.15], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.4, 0.6, 0.25], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.55, 0.65, 0.45], size: [0.1, 0.1, 0.1]}
  # stand under TSL 3 (top at z 0.20) and a cube above it (bottom at z 0.40)
  - {type: box, center: [0.6, -0.1, 0.05], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.6, -0.1, 0.15], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.6, -0.1, 0.45], size: [0.1, 0.1, 0.1]}
  # wall beside TSL 4 and a cube behind it, on the floor
  - {type: box, center: [0.4, -0.35, 0.05], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.4, -0.35, 0.15], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.55, -0.25, 0.05], size: [0.1, 0.1, 0.1]}
  # column between TSL 2 and TSL 3 (top at z 0.30)
  - {type: box, center: [0.55, 0.2, 0.05], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.55, 0.2, 0.15], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.55, 0.2, 0.25], size: [0.1, 0.1, 0.1]}
  # cube in front of the I-B TSL 1
  - {type: box, center: [0.45, 0, 0.55], size: [0.1, 0.1, 0.1]}
  # scattered cubes
  - {type: box, center: [0.25, 0.4, 0.05], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.25, -0.45, 0.05], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [-0.2, 0.35, 0.05], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [-0.2, 0.35, 0.15], size: [0.1, 0.1, 0.1]}
  - {type: box, center: [0.3, 0.25, 0.6], size: [0.1, 0.1, 0.1]}
