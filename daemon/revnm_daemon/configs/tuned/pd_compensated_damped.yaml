# Tuned pd_compensated_damped controller (revnm_tools.tuning; rerun: tools/tune_gains.py pd_compensated_damped --budget 60 --seed 0 --start tuned).
# Search: the starting point (tuned), 32 scrambled Sobol points (seed 0), then coordinate refinement (step 0.125, halving); the same for every controller.
# Budget: 60 closed-loop evaluations. Box: kp.boom [4, 100] log, kp.arm [3, 75] log, kd.boom [0.02, 2] log, kd.arm [0.01, 1] log, scale.boom [0, 1], scale.arm [0, 1], pressure_gain.boom [0.01, 1] log, pressure_gain.arm [0.01, 1] log, pressure_cutoff.* [0.1, 2] log.
# Objective: RMSE_path + RMSE_trajectory (eq 33, m), mean over the paths simulation_circle, experiment_circle, lift_stroke, s_curve; lockstep, nominal network, HIL seed 0; a run not reaching done counts +inf (tick overruns rerun, at most twice).
# Best: evaluation 59, mean path 1.41 cm, mean trajectory 5.68 cm. Date: 2026-12-17; wall time 4.8 min. Log: pd_compensated_damped.json
name: pd_compensated_damped
controller:
  kind: pd_compensated
  kp:
    boom: 71.129227
    arm: 16.428091
  kd:
    boom: 0.034229
    arm: 0.259181
  scale:
    boom: 0.558413
    arm: 0.471064
  pressure_gain:
    boom: 1.0
    arm: 0.130122
  pressure_cutoff:
    boom: 0.230069
    arm: 0.230069
daemon: {}
tuning:
  objective_m: 0.0709
  path_m: 0.01407
  trajectory_m: 0.05683
  evaluation: 59
  budget: 60
  evaluations: 60
  machine_minutes: 108.21
  stopped: budget
  sampler: sobol
  seed: 0
  repeats: 1
  start: tuned
  machine: excavator-39t
  machine_digest: 4e14097d1898849a382704264a517b57371cd4569a32618bd728e68e348d863d
