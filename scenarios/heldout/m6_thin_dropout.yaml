# Held out of training: a small screw in a thin sheet, a camera that drops frames.
name: m6-thin-dropout
description: M6x20 hex bolt, ISO 273 medium (6.6 mm), 8 mm sheet, 10 % lost frames
joint:
  bolt_size: M6             # ISO 4017: s = 10, k = 4, d_w = 8.88 mm
  bolt_length_mm: 20.0
  clearance_class: medium   # ISO 273 medium: 6.6 mm, radial clearance 0.3 mm
  plate_thickness_mm: 8.0   # max tilt atan(0.6/8) = 4.3 deg
initial_pose:
  tilt_max_deg: 2.5
  offset_max_mm: 0.25
sensing:
  vision_noise_mm: 0.04
  vision_noise_deg: 0.06
  dropout_probability: 0.1
episode:
  offset_tol_mm: 0.08
  max_shaft_move_mm: 0.25
  max_tilt_step_deg: 2.0
