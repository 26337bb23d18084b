# Held out of training: a socket head cap screw in a fine hole through a thin plate.
name: m10-socket-cap-fine
description: M10x30 socket head cap screw (ISO 4762), ISO 273 fine hole (10.5 mm), 15 mm plate
joint:
  bolt_size: M10            # ISO 4762: d_k = 16, k = 10, d_w = 15.33 mm
  head_type: socket_cap
  bolt_length_mm: 30.0
  clearance_class: fine     # ISO 273 fine: 10.5 mm, radial clearance 0.25 mm
  plate_thickness_mm: 15.0  # max tilt atan(0.5/15) = 1.9 deg
  friction_wall: 0.12       # oiled
initial_pose:
  tilt_max_deg: 1.2
  offset_max_mm: 0.22
sensing:
  vision_noise_mm: 0.05
  vision_noise_deg: 0.05
episode:
  offset_tol_mm: 0.1
  max_shaft_move_mm: 0.3
  max_tilt_step_deg: 1.0
