# Held out of training: M16 in a fine hole, a slightly miscalibrated camera, oily joint.
name: m16-fine-biased
description: M16x50 hex bolt, ISO 273 fine (17 mm), 18 mm plate, 0.02 mm vision bias
joint:
  bolt_size: M16            # ISO 4017: s = 24, k = 10, d_w = 22.49 mm
  bolt_length_mm: 50.0
  clearance_class: fine     # ISO 273 fine: 17 mm, radial clearance 0.5 mm
  plate_thickness_mm: 18.0  # max tilt atan(1/18) = 3.2 deg
  friction_wall: 0.2
initial_pose:
  tilt_max_deg: 2.0
  offset_max_mm: 0.45
sensing:
  vision_bias_mm: 0.02      # calibration off by 20 um
episode:
  offset_tol_mm: 0.12
  max_shaft_move_mm: 0.5
