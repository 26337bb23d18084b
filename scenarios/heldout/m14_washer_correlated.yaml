# Held out of training: M14 on a hardened washer, the bolt slid down the wall on loading.
name: m14-washer-correlated
description: M14x50 hex bolt, ISO 273 medium (15.5 mm), 25 mm plate, 2.5 mm washer
joint:
  bolt_size: M14            # ISO 4017: s = 21, k = 8.8, d_w = 19.64 mm
  bolt_length_mm: 50.0
  clearance_class: medium   # ISO 273 medium: 15.5 mm, radial clearance 0.75 mm
  plate_thickness_mm: 25.0  # max tilt atan(1.5/25) = 3.4 deg
  washer_thickness_mm: 2.5  # ISO 7089 washer for M14
  washer_stiffness_n_per_mm: 0.0  # hardened steel: rigid
initial_pose:
  tilt_max_deg: 2.5
  offset_max_mm: 0.6
  tilt_follows_offset: true # the head leans the way it slid
episode:
  offset_tol_mm: 0.15
