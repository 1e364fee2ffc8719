# Tuned hybrid_contour controller (revnm_tools.tuning; rerun: tools/tune_gains.py hybrid_contour --budget 60 --seed 0 --repeats 2 --start tuned).
# Search: the starting point (tuned), 8 scrambled Sobol points (seed 0), then coordinate refinement (step 0.125, halving; joint moves first, damping with gain (pressure_gain.boom x1 pressure_gain.arm x1 kp.boom x0.333 kp.arm x0.333); pattern moves along the joint moves); the same for every controller.
# Budget: 60 closed-loop evaluations. Box: schedule_exponent.boom [0, 2], schedule_exponent.arm [0, 2], supply_gain.boom [0, 2], supply_gain.arm [0, 2], supply_margin.* [0, 3e+06], ki.boom [0.3, 10] log, ki.arm [0.3, 10] log, compensation_switch.boom [0, 1], compensation_switch.arm [0, 1], contour_gain.boom [0.1, 20] log, contour_gain.arm [0.1, 20] log, contour_ki.* [0.5, 100] log, contour_limit.* [0.01, 0.2] log, kp.boom [4, 100] log, kp.arm [3, 75] log, kd.boom [0.02, 2] log, kd.arm [0.01, 1] log, scale.boom [0, 1], scale.arm [0, 1], k1.* [0.6, 5] log, k2.* [0.6, 5] log, k3.* [0.6, 5] log, smoothing_time [0, 0.4], inversion_share [0, 1], preview [0, 0.2], pressure_gain.boom [0.01, 1] log, pressure_gain.arm [0.01, 1] log, pressure_cutoff.* [0.1, 2] log.
# Objective: RMSE_path + RMSE_trajectory (eq 33, m), mean over the paths simulation_circle, experiment_circle, lift_stroke, s_curve; lockstep, nominal network, the mean over HIL seeds 0-1; a run not reaching done counts +inf (tick overruns rerun, at most twice).
# Best: evaluation 55, mean path 0.69 cm, mean trajectory 1.18 cm. Date: 2026-12-18; wall time 21.6 min. Log: hybrid_contour.json
# Start: the tuned file from before the hand grid (da25e1d: objective 2.60 cm), the start the file it replaces was tuned from with --pattern all (1.93 cm); this search is the default one (--pattern joint) and reached 1.87; docs/PRECISION.md, "Starts from rest and the supply".
name: hybrid_contour
controller:
  kind: hybrid
  schedule_exponent:
    boom: 1.5
    arm: 0.5
  supply_gain:
    boom: 0.625
    arm: 0.25
  supply_margin:
    boom: 1750000.0
    arm: 1750000.0
  ki:
    boom: 3.0
    arm: 4.650301
  compensation_switch:
    boom: 0.25
    arm: 0.0
  contour_gain:
    boom: 0.515669
    arm: 1.939227
  contour_ki:
    boom: 19.392274
    arm: 19.392274
  contour_limit:
    boom: 0.023644
    arm: 0.023644
  kp:
    boom: 44.72136
    arm: 15.000001
  kd:
    boom: 0.632456
    arm: 0.562342
  scale:
    boom: 0.75
    arm: 0.5
  k1:
    boom: 0.782084
    arm: 0.782084
  k2:
    boom: 0.912432
    arm: 0.912432
  k3:
    boom: 1.550262
    arm: 1.550262
  smoothing_time: 0.05
  inversion_share: 0.75
  preview: 0.025
  pressure_gain:
    boom: 0.562341
    arm: 0.562341
  pressure_cutoff:
    boom: 0.5
    arm: 0.5
daemon: {}
tuning:
  objective_m: 0.01867
  path_m: 0.00691
  trajectory_m: 0.01176
  evaluation: 55
  budget: 60
  evaluations: 60
  machine_minutes: 214.74
  stopped: budget
  sampler: sobol
  sobol_points: 8
  pattern: joint
  seed: 0
  repeats: 2
  start: tuned
  machine: excavator-39t
  machine_digest: 4e14097d1898849a382704264a517b57371cd4569a32618bd728e68e348d863d
  model_sha256: d83ca92f6d0524315356ed03a0c3a6190288296f14bde996ce6ae403c50e9819
