# MOIRs Mark-2 modular library: the one place where its numbers live.
# Sources: (A) the authors' public URDF generator, (P) the paper, (S) moirs-gym's assumptions
# (see ../docs/library.md). Lengths in metres, masses in kg, angles in degrees.
name: MOIRs Mark-2

variants:
  H:
    actuator: Kinova KA-75+
    actuator_mass: 0.57        # (P)
    speed_rpm: 12.2            # (P)
    torque_nominal: 12.0       # (P) tau_nom, Nm
    torque_peak: 30.5          # (P) tau_max, Nm
    max_count: 3               # (P) epsilon
    casing_mass: 0.12          # (S)
  L:
    actuator: Kinova KA-58
    actuator_mass: 0.357
    speed_rpm: 20.3
    torque_nominal: 3.6
    torque_peak: 6.8
    max_count: 3
    casing_mass: 0.10

twist_unit:                    # (A), rigid with the module's input side
  mass: 0.2655
  inertia_principal: [6.36e-4, 5.15e-4, 7.76e-4]
  # Box envelope in the twist unit's own frame (= the Ip1 port frame). With Ip2 on the -x face
  # (see ports), the envelope spans x in [-0.075, 0.057].
  size: [0.132, 0.095, 0.085]
  center: [-0.009, 0.0, 0.0425]

casing:                        # (A) actuator + casing, a cylinder on the joint axis ending at the flange
  diameter: 0.085
  length: 0.118
  boss_diameter: 0.100

# Offsets in the input-port frame (A). pivot = Trans(pivot_offset) . RotY(pivot_rotation_deg + alpha);
# joint frame = pivot . Trans(0, 0, joint_offset).
ports:
  Ip1: {pivot_offset: [0.0, 0.0, 0.0747], pivot_rotation_deg: 0.0, joint_offset: 0.073}
  Ip2: {pivot_offset: [-0.0297, 0.0, 0.075], pivot_rotation_deg: -90.0, joint_offset: 0.073}

units:                         # (P)
  1: {port: Ip1, link: false}
  2: {port: Ip2, link: false}
  3: {port: Ip1, link: true}
  4: {port: Ip2, link: true}

twist_angles_deg: [-45, -30, -15, 0, 15, 30, 45, 60, 75, 90]   # (P), 15 deg slots, asymmetric

# Output port origins in the joint frame; the port frame is Trans(origin) . RotY(90).
links:
  S1: {kind: straight, port: [0.220, 0.0, -0.015], mass: 0.109, source: A}
  S2: {kind: straight, port: [0.400, 0.0, -0.015], mass: 0.200, source: S}
  C1: {kind: curved,   port: [0.115, 0.0, -0.105], mass: 0.071, source: A}
  C2: {kind: curved,   port: [0.300, 0.0, -0.200], mass: 0.160, source: S}

link_sections:                 # (A)
  straight: {collar_diameter: 0.086, collar_height: 0.030, width: 0.087, height: 0.100}
  curved: {plate_thickness: 0.004, width: 0.080, bend_radius: 0.035}

joint:
  limit_deg: 180.0             # +/- limit of every revolute joint (S)

rules:                         # (P) assembly rules
  first_variant: H
  last_variant_above_dof: {dof: 3, variant: L}   # with more than 3 DoF the last module is L
  order: [H, L]                # never H after L
  dof_min: 2
  dof_max: 6

frames:
  tool_mass: 1.0e-6            # pure frames (base, tool0) get a tiny explicit inertial
