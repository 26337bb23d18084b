# Default scenario: an M12 hex bolt in a medium clearance hole, small tilt and offset after
# loading. Every section is written out; any field left out of another scenario file takes
# the value shown here. Schema and units: twin/scenario.py (units are in the field names).
name: default
description: M12x40 hex bolt, ISO 273 medium hole, 20 mm plate, uniform initial error

joint:
  bolt_size: M12            # ISO 4017 hex head: s = 18, k = 7.5, d_w = 16.63 mm
  head_type: hex            # or socket_cap (ISO 4762)
  bolt_length_mm: 40.0      # ISO 4017 preferred length for M12 (l = 40 mm)
  clearance_class: medium   # ISO 273 medium series: 13.5 mm for M12 (c = 0.75 mm radial)
  hole_diameter_mm: null    # null: take the hole from the ISO 273 table above
  plate_thickness_mm: 20.0  # assumed flange plate; gives max tilt atan(2c/t) = 4.29 deg
  friction_wall: 0.15       # steel on steel, dry/lightly oiled; VDI 2230 friction class B
  friction_bearing: 0.15    # head bearing friction mu_K, VDI 2230 class B (0.10-0.16)
  washer_thickness_mm: 0.0  # no washer: the head bears on the plate
  washer_stiffness_n_per_mm: 0.0  # 0 = rigid (only used with a washer or gasket)

station:                    # station values are assumptions, to identify on the real station
  socket_stiffness_n_per_mm: 200.0        # lateral compliance of socket + shaft
  socket_axial_stiffness_n_per_mm: 50.0   # soft axial spring keeping the socket seated
  socket_rot_stiffness_nmm_per_deg: 20.0  # lets an upright bolt translate (METHOD.md note)
  socket_angular_play_deg: 0.02           # fit play of the hex in the socket
  socket_slip_moment_nmm: 3.0             # friction moment of the float: corrections stay
  socket_disengage_mm: 0.5                # socket slips off the head beyond this deflection
  servo_v_max_mm_s: 20.0    # small precision x-y stage
  servo_a_max_mm_s2: 2000.0 # 0.2 g: a 0.6 mm move takes 40 ms
  servo_kp_per_s: 200.0     # position loop bandwidth ~30 Hz, settles within one 0.05 s step
  servo_substep_s: 0.0005   # servo model's internal integration step

initial_pose:               # paper sec. 5: "randomly ... in a small range under the boundary
  distribution: uniform     #   condition of the bolt hole"; infeasible draws are redrawn
  tilt_max_deg: 3.0         # a few degrees, below the 4.29 deg the clearance allows
  offset_max_mm: 0.6        # tenths of a mm, inside the 0.75 mm radial clearance
  tilt_std_deg: 1.0         # (normal distribution only)
  offset_std_mm: 0.25       # (normal distribution only)
  bias_s_x_mm: 0.0          # no systematic fixture offset
  bias_s_y_mm: 0.0
  bias_tilt_deg: 0.0
  tilt_follows_offset: false  # independent tilt and offset
  table: null               # no measured-pose table

sensing:
  vision_noise_mm: 0.1      # paper sec. 5: average vision measurement error 0.1 mm
  vision_noise_deg: 0.05    # assumed; the paper quotes no angle error
  vision_bias_mm: 0.0       # calibrated camera
  vision_bias_deg: 0.0
  dropout_probability: 0.0  # every frame arrives

episode:
  max_steps: 40
  tilt_tol_deg: 0.25        # assumed acceptance before tightening
  offset_tol_mm: 0.15       # assumed; above the 0.1 mm vision noise so success is observable
  max_shaft_move_mm: 0.6    # per step and axis; the servo covers it in 40 ms < step_time_s
  max_tilt_step_deg: 2.0    # rotation actions ask for at most this tilt change per step
  shaft_travel_max_mm: 3.0  # setpoints clipped to this radius round the engagement point
  jam_force_n: 60.0         # hole-wall force that counts as jammed (failure)
  step_time_s: 0.05         # vision frame + servo move per decision
  reward: adaptive          # paper eq. (16); baselines: linear, sparse, hierarchical
  reward_normalisation: clearance  # paper eq. (20) uses 90 deg / hole radius ("paper")
  move_cost: 0.0            # reward cost per move (cycle time); algorithms may set their own
  rotation_model: contact   # M = approach the wall and pivot (twin/kinematics.py); or lever
  acceptance: true_state    # episode ends when the true pose is in tolerance; or measured
  acceptance_z: 2.0         # measured: estimate + 2 sigma inside the tolerances

plant:
  communication_step_s: 0.01  # 5 co-simulation steps per environment step
  servo_fmu: default        # the shipped fmus/servo_xy
  bolt_fmu: default         # the shipped fmus/bolt_exudyn
