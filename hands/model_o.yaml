# Yale OpenHand Model O, revolute-revolute fingers.
# Units: SI (m, rad). Hand frame: origin at the palm centre in the plane of the
# proximal joints, z normal to the palm toward the fingers, y toward the thumb.
# No public source gives the pulley radii or spring constants of this hand: the
# values marked NOMINAL are starting points that calibration may override.
name: model_o
description: Yale OpenHand Model O (three fingers, two swivel), revolute-revolute joints

pulleys:
  motor: 0.00475     # r_m, NOMINAL: pulley diameter 9.5 mm (openhand-hardware Model F3 params.txt)
  proximal: 0.008    # r_p, NOMINAL: Rp 8 (Model F3 params.txt, units unstated, read as mm)
  distal: 0.0072     # r_d, NOMINAL: Rd 7.2 (Model F3 params.txt)

springs:
  proximal: 2.8      # k_p, NOMINAL: Kp 2.8 (Model F3 params.txt; only k_d/k_p matters to Gamma)
  distal: 3.8        # k_d, NOMINAL: Kd 3.8 (Model F3 params.txt)

links:
  proximal: 0.0625   # joint to joint: openhand-hardware STEP finger_pp_*, pin bores
  distal: 0.048      # joint to tip, about 48 mm (same source)

joint_limits:        # rad; avishais/gazebo_adaptive_hand_simulator
  proximal: [0.0, 3.0]
  distal: [0.0, 1.27]

abduction:
  angle_deg: 30.0    # fixed during estimation, as in the paper (Sec. 6.1); read from its motor encoder
  motor: abduction

# flexion_axis and extension (the straight finger's direction) are given at zero
# abduction; swivel +1/-1 turns the whole finger about
# the palm normal by +/- the abduction angle (the two swivel fingers move symmetrically).
# contact: the fingertip contact in the distal link frame [along the link, toward the
# palm side], m: the tip round (radius about 9.8 mm) is centred 37.5 mm from the
# distal joint (openhand-hardware STEP), and the contact is on its inner face. NOMINAL.
fingers:
  - name: right
    base: [0.026, -0.0304, 0.0]     # openhand-hardware a1_o.STEP
    flexion_axis: [-1.0, 0.0, 0.0]  # closes toward +y (the thumb)
    extension: [0.0, -0.3894, 0.9211]  # leans 0.4 rad outward at rest (NOMINAL)
    swivel: 1
    motor: right
    contact: [0.0375, 0.0098]
  - name: left
    base: [-0.026, -0.0304, 0.0]    # openhand-hardware a1_o.STEP
    flexion_axis: [-1.0, 0.0, 0.0]
    extension: [0.0, -0.3894, 0.9211]
    swivel: -1
    motor: left
    contact: [0.0375, 0.0098]
  - name: thumb
    base: [0.0, 0.040, 0.0]         # openhand-hardware a1_o.STEP
    flexion_axis: [1.0, 0.0, 0.0]   # closes toward -y
    extension: [0.0, 0.3894, 0.9211]   # leans 0.4 rad outward at rest (NOMINAL)
    swivel: 0
    motor: thumb
    contact: [0.0375, 0.0098]

# Dynamixel motors: openhand_node hands.py (order abduction, right, left, thumb;
# motorDir [1, 1, -1, 1]). Ids are the OpenHand defaults; change them to your bus.
motors:
  - {name: abduction, id: 1, direction: 1, kind: abduction}
  - {name: right, id: 2, direction: 1, kind: finger}
  - {name: left, id: 3, direction: -1, kind: finger}
  - {name: thumb, id: 4, direction: 1, kind: finger}

# Contacts in grasp-frame order (eq. 5): p1, p2, p3 define the grasp frame.
contacts:
  - {finger: right}
  - {finger: left}
  - {finger: thumb}

# Optional second tag fixed on the palm (camera-to-hand registration).
palm_tag:
  id: 1
  size: 0.03
  position: [0.0, -0.055, 0.0]
  quaternion_xyzw: [0.0, 0.0, 0.0, 1.0]
