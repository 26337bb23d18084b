# The shipped ServoXY bound explicitly (what "servo_fmu: default" does implicitly); a
# template for your own servo FMU: change fmu, the variable names and the unit scales.
role: servo
fmu: "{fmu_dir}/ServoXY.fmu"
inputs:
  x_set_mm: {variable: x_set_mm, scale: 1.0}
  y_set_mm: {variable: y_set_mm, scale: 1.0}
outputs:
  x_mm: {variable: x_mm, scale: 1.0}
  y_mm: {variable: y_mm, scale: 1.0}
# ServoXY declares the shipped servo's parameters, so the twin sets them from the scenario's
# station.servo_*: these repeat the default station's, and a value that differs is an
# error. Your own FMU gets the parameters listed here, in its own names and units.
parameters:
  kp_per_s: 200.0
  v_max_mm_s: 20.0
  a_max_mm_s2: 2000.0
  substep_s: 0.0005
communication_step_s: 0.01
