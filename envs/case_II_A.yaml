name: case-II-A
description: >-
  Case study II-A: a vertical-farm cell 0.55 x 0.55 x 0.7 m with three shelves of pots in front of the robot and a seedling tray 0.3 x 0.3 x 0.1 m beside it; pick in the tray (TSL 1), drop in a pot (TSL 2), position only; TSLs 3-6 (neighbouring pots) in extra.verify_tsls.
base: {position: [0, 0, 0], rpy_deg: [0, 0, 0]}
tolerance: {position: 0.005, angle_deg: 3.0}
safety_margin: 0.01
payload_kg: 0.0
floor: true
conventional_only: false
tsls:
  - {position: [0.05, -0.22, 0.16]}  # TSL 1: pick, 0.06 m above the tray's top
  - {position: [0.27, -0.08, 0.29]}  # TSL 2: drop, 0.06 m above the rim of the front pot at y -0.08 on shelf 1
obstacles:
  # four corner posts 0.03 x 0.03 x 0.70 (the cell spans x 0.20..0.75, y -0.275..0.275, z 0..0.70)
  - {type: box, center: [0.215, -0.26, 0.35], size: [0.03, 0.03, 0.7]}
  - {type: box, center: [0.215, 0.26, 0.35], size: [0.03, 0.03, 0.7]}
  - {type: box, center: [0.735, -0.26, 0.35], size: [0.03, 0.03, 0.7]}
  - {type: box, center: [0.735, 0.26, 0.35], size: [0.03, 0.03, 0.7]}
  # back panel
  - {type: box, center: [0.74, 0, 0.35], size: [0.02, 0.55, 0.7]}
  # three shelves, 0.02 thick (tops at z 0.16, 0.41, 0.66)
  - {type: box, center: [0.475, 0, 0.15], size: [0.55, 0.55, 0.02]}
  - {type: box, center: [0.475, 0, 0.4], size: [0.55, 0.55, 0.02]}
  - {type: box, center: [0.475, 0, 0.65], size: [0.55, 0.55, 0.02]}
  # pots on shelf 1 (radius 0.035, height 0.07; rim at z 0.23)
  - {type: cylinder, center: [0.27, -0.16, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, -0.08, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, 0, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, 0.08, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, 0.16, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.41, -0.16, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.41, -0.08, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.41, 0, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.41, 0.08, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.41, 0.16, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.55, -0.16, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.55, -0.08, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.55, 0, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.55, 0.08, 0.195], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.55, 0.16, 0.195], radius: 0.035, length: 0.07}
  # pots on shelf 2 (radius 0.035, height 0.07; rim at z 0.48)
  - {type: cylinder, center: [0.27, -0.16, 0.445], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, -0.08, 0.445], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, 0, 0.445], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, 0.08, 0.445], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, 0.16, 0.445], radius: 0.035, length: 0.07}
  # pots on shelf 3 (radius 0.035, height 0.07; rim at z 0.73)
  - {type: cylinder, center: [0.27, -0.16, 0.695], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, -0.08, 0.695], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, 0, 0.695], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, 0.08, 0.695], radius: 0.035, length: 0.07}
  - {type: cylinder, center: [0.27, 0.16, 0.695], radius: 0.035, length: 0.07}
  # seedling tray 0.3 x 0.3 x 0.1 beside the robot (top at z 0.10)
  - {type: box, center: [0, -0.3, 0.05], size: [0.3, 0.3, 0.1]}
extra:
  verify_tsls:  # neighbouring pots, checked after the design, not optimised
    - {position: [0.27, 0, 0.29]}  # TSL 3: front pot at y +0.00, shelf 1
    - {position: [0.27, 0.08, 0.29]}  # TSL 4: front pot at y +0.08, shelf 1
    - {position: [0.27, 0.16, 0.29]}  # TSL 5: front pot at y +0.16, shelf 1
    - {position: [0.27, -0.16, 0.29]}  # TSL 6: front pot at y -0.16, shelf 1
