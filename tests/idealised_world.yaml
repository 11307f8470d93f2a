# The model world before its calibration errors (Mismatch.idealised()): the world the
# writing tests' seeds and figures were chosen and measured on.
world:
  mismatch:
    pulley_rel: 0.02
    spring_rel: 0.10
    per_finger: false
    contact_sigma: 0.0005
    motor_zero_sigma: 0.0
    camera_pos_error: 0.0
    camera_rot_error_deg: 0.0
    screen_grasp: true
# the hand-parameter fit told this world's errors: one pulley factor for the hand and
# an exact camera-to-hand calibration
estimation:
  per_finger_fit: false
  camera_pos_prior: 0.0
  camera_rot_prior_deg: 0.0
