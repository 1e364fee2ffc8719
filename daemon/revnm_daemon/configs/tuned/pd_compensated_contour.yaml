# Tuned pd_compensated_contour controller (revnm_tools.tuning; rerun: tools/tune_gains.py pd_compensated_contour --budget 60 --seed 0 --repeats 2 --start tuned).
# Search: the starting point (tuned), 8 scrambled Sobol points (seed 0), then coordinate refinement (step 0.125, halving); the same for every controller.
# Budget: 60 closed-loop evaluations. Box: schedule_exponent.boom [0, 2], schedule_exponent.arm [0, 2], supply_gain.boom [0, 2], supply_gain.arm [0, 2], supply_margin.* [0, 3e+06], ki.boom [0.3, 10] log, ki.arm [0.3, 10] log, compensation_switch.boom [0, 1], compensation_switch.arm [0, 1], contour_gain.boom [0.1, 20] log, contour_gain.arm [0.1, 20] log, contour_ki.* [0.5, 100] log, contour_limit.* [0.01, 0.2] log, kp.boom [4, 100] log, kp.arm [3, 75] log, kd.boom [0.02, 2] log, kd.arm [0.01, 1] log, scale.boom [0, 1], scale.arm [0, 1], pressure_gain.boom [0.01, 1] log, pressure_gain.arm [0.01, 1] log, pressure_cutoff.* [0.1, 2] log.
# Objective: RMSE_path + RMSE_trajectory (eq 33, m), mean over the paths simulation_circle, experiment_circle, lift_stroke, s_curve; lockstep, nominal network, the mean over HIL seeds 0-1; a run not reaching done counts +inf (tick overruns rerun, at most twice).
# Best: evaluation 57, mean path 0.99 cm, mean trajectory 3.13 cm. Date: 2026-12-18; wall time 23.6 min. Log: pd_compensated_contour.json
# Start: the previous tuned file (da25e1d), the best of the same grid of pressure_gain and kp on the tuning set; docs/PRECISION.md, "The loop's limit".
name: pd_compensated_contour
controller:
  kind: pd_compensated
  schedule_exponent:
    boom: 1.25
    arm: 0.75
  supply_gain:
    boom: 0.75
    arm: 0.5
  supply_margin:
    boom: 2125000.0
    arm: 2125000.0
  ki:
    boom: 0.805456
    arm: 3.0
  compensation_switch:
    boom: 0.375
    arm: 0.125
  contour_gain:
    boom: 1.000001
    arm: 3.760602
  contour_ki:
    boom: 19.392274
    arm: 19.392274
  contour_limit:
    boom: 0.105737
    arm: 0.105737
  kp:
    boom: 71.129227
    arm: 36.734328
  kd:
    boom: 0.192485
    arm: 0.08196
  scale:
    boom: 1.0
    arm: 0.721064
  pressure_gain:
    boom: 1.0
    arm: 0.73173
  pressure_cutoff:
    boom: 0.158208
    arm: 0.158208
daemon: {}
tuning:
  objective_m: 0.04115
  path_m: 0.00989
  trajectory_m: 0.03126
  evaluation: 57
  budget: 60
  evaluations: 60
  machine_minutes: 214.31
  stopped: budget
  sampler: sobol
  sobol_points: 8
  seed: 0
  repeats: 2
  start: tuned
  machine: excavator-39t
  machine_digest: 4e14097d1898849a382704264a517b57371cd4569a32618bd728e68e348d863d
