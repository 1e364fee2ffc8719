# Tuned hybrid_damped controller (revnm_tools.tuning; rerun: tools/tune_gains.py hybrid_damped --budget 60 --seed 0 --start tuned).
# Search: the starting point (tuned), 32 scrambled Sobol points (seed 0), then coordinate refinement (step 0.125, halving); the same for every controller.
# Budget: 60 closed-loop evaluations. Box: kp.boom [4, 100] log, kp.arm [3, 75] log, kd.boom [0.02, 2] log, kd.arm [0.01, 1] log, scale.boom [0, 1], scale.arm [0, 1], k1.* [0.6, 5] log, k2.* [0.6, 5] log, k3.* [0.6, 5] log, smoothing_time [0, 0.4], inversion_share [0, 1], preview [0, 0.2], pressure_gain.boom [0.01, 1] log, pressure_gain.arm [0.01, 1] log, pressure_cutoff.* [0.1, 2] log.
# Objective: RMSE_path + RMSE_trajectory (eq 33, m), mean over the paths simulation_circle, experiment_circle, lift_stroke, s_curve; lockstep, nominal network, HIL seed 0; a run not reaching done counts +inf (tick overruns rerun, at most twice).
# Best: evaluation 59, mean path 1.40 cm, mean trajectory 2.51 cm. Date: 2026-12-17; wall time 5.3 min. Log: hybrid_damped.json
name: hybrid_damped
controller:
  kind: hybrid
  kp:
    boom: 29.906976
    arm: 10.031105
  kd:
    boom: 0.355656
    arm: 0.177828
  scale:
    boom: 0.75
    arm: 0.375
  k1:
    boom: 0.6
    arm: 0.6
  k2:
    boom: 0.7
    arm: 0.7
  k3:
    boom: 0.912432
    arm: 0.912432
  smoothing_time: 0.05
  inversion_share: 0.75
  preview: 0.025
  pressure_gain:
    boom: 0.1
    arm: 0.1
  pressure_cutoff:
    boom: 0.5
    arm: 0.5
daemon: {}
tuning:
  objective_m: 0.03912
  path_m: 0.01401
  trajectory_m: 0.02511
  evaluation: 59
  budget: 60
  evaluations: 60
  machine_minutes: 112.07
  stopped: budget
  sampler: sobol
  seed: 0
  repeats: 1
  start: tuned
  machine: excavator-39t
  machine_digest: 4e14097d1898849a382704264a517b57371cd4569a32618bd728e68e348d863d
  model_sha256: d83ca92f6d0524315356ed03a0c3a6190288296f14bde996ce6ae403c50e9819
