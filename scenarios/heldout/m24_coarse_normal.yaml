# Held out of training: a large bolt in a coarse hole, normally distributed errors.
name: m24-coarse-normal
description: M24x90 hex bolt, ISO 273 coarse (28 mm), 35 mm plate, normal initial errors
joint:
  bolt_size: M24            # ISO 4017: s = 36, k = 15, d_w = 33.61 mm
  bolt_length_mm: 90.0
  clearance_class: coarse   # ISO 273 coarse: 28 mm, radial clearance 2.0 mm
  plate_thickness_mm: 35.0  # max tilt atan(4/35) = 6.5 deg
initial_pose:
  distribution: normal
  tilt_max_deg: 4.5
  offset_max_mm: 1.6
  tilt_std_deg: 1.5
  offset_std_mm: 0.6
sensing:
  vision_noise_mm: 0.15
  vision_noise_deg: 0.08
episode:
  offset_tol_mm: 0.3
  max_shaft_move_mm: 1.0
  max_tilt_step_deg: 3.0
  max_steps: 50
