# Tuned pd controller (revnm_tools.tuning; rerun: tools/tune_gains.py pd --budget 60 --seed 0 --start tuned).
# Search: the starting point (tuned), 32 scrambled Sobol points (seed 0), then coordinate refinement (step 0.125, halving); the same for every controller.
# Budget: 60 closed-loop evaluations. Box: kp.boom [4, 100] log, kp.arm [3, 75] log, kd.boom [0.02, 2] log, kd.arm [0.01, 1] log.
# Objective: RMSE_path + RMSE_trajectory (eq 33, m), mean over the paths simulation_circle, experiment_circle, lift_stroke, s_curve; lockstep, nominal network, HIL seed 0; a run not reaching done counts +inf (tick overruns rerun, at most twice).
# Best: evaluation 58, mean path 2.55 cm, mean trajectory 8.58 cm. Date: 2026-12-17; wall time 5.0 min. Log: pd.json
name: pd
controller:
  kind: pd
  kp:
    boom: 38.716435
    arm: 15.996158
  kd:
    boom: 0.066677
    arm: 0.191923
daemon: {}
tuning:
  objective_m: 0.11133
  path_m: 0.02549
  trajectory_m: 0.08585
  evaluation: 58
  budget: 60
  evaluations: 60
  machine_minutes: 109.76
  stopped: budget
  sampler: sobol
  seed: 0
  repeats: 1
  start: tuned
  machine: excavator-39t
  machine_digest: 4e14097d1898849a382704264a517b57371cd4569a32618bd728e68e348d863d
