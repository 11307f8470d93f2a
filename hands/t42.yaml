# Yale OpenHand Model T42, revolute-revolute fingers.
# Units: SI (m, rad). Hand frame: origin midway between the proximal pivots,
# z normal to the palm toward the fingers, y from finger "a" to finger "b".
# Values marked NOMINAL have no public source for this hand; calibration may override them.
name: t42
description: Yale OpenHand Model T42 (two opposing fingers), revolute-revolute joints

pulleys:
  motor: 0.00475     # r_m, NOMINAL: pulley diameter 9.5 mm (openhand-hardware Model F3 params.txt)
  proximal: 0.008    # r_p, NOMINAL: Rp 8 (Model F3 params.txt)
  distal: 0.0072     # r_d, NOMINAL: Rd 7.2 (Model F3 params.txt)

springs:
  proximal: 2.8      # k_p, NOMINAL: Kp 2.8 (Model F3 params.txt)
  distal: 3.8        # k_d, NOMINAL: Kd 3.8 (Model F3 params.txt)

links:
  proximal: 0.0625   # openhand-hardware STEP finger_pp_*, pin bores
  distal: 0.048      # about 48 mm joint to tip (same source)

joint_limits:        # rad; avishais/gazebo_adaptive_hand_simulator
  proximal: [0.0, 3.0]
  distal: [0.0, 1.57]

fingers:
  - name: a
    base: [0.0, -0.030, 0.0]        # pivots about 60 mm apart: openhand-hardware c1_t42.STEP
    flexion_axis: [-1.0, 0.0, 0.0]  # closes toward +y
    extension: [0.0, -0.3894, 0.9211]  # leans 0.4 rad outward at rest (NOMINAL)
    motor: a
    contact: [0.0375, 0.0098]       # NOMINAL, as for the Model O fingertip
  - name: b
    base: [0.0, 0.030, 0.0]
    flexion_axis: [1.0, 0.0, 0.0]   # closes toward -y
    extension: [0.0, 0.3894, 0.9211]   # leans 0.4 rad outward at rest (NOMINAL)
    motor: b
    contact: [0.0375, 0.0098]

motors:
  - {name: a, id: 1, direction: 1, kind: finger}
  - {name: b, id: 2, direction: 1, kind: finger}

# Sec. 5.2: finger b's contact is split into two virtual contacts p2, p3 a few mm
# apart across the fingertip width (31.75 mm), driven by the same motor. We count
# finger b's spring energy once, which is what the paper's halving of k_p, k_d for
# each of the two virtual fingers achieves.
contacts:
  - {finger: a}
  - {finger: b, lateral: -0.004}
  - {finger: b, lateral: 0.004}
