# Tuned pd_compensated controller (revnm_tools.tuning; rerun: tools/tune_gains.py pd_compensated --budget 60 --seed 0 --start tuned).
# Search: the starting point (tuned), 32 scrambled Sobol points (seed 0), then coordinate refinement (step 0.125, halving); the same for every controller.
# Budget: 60 closed-loop evaluations. Box: kp.boom [4, 100] log, kp.arm [3, 75] log, kd.boom [0.02, 2] log, kd.arm [0.01, 1] log, scale.boom [0, 1], scale.arm [0, 1].
# Objective: RMSE_path + RMSE_trajectory (eq 33, m), mean over the paths simulation_circle, experiment_circle, lift_stroke, s_curve; lockstep, nominal network, HIL seed 0; a run not reaching done counts +inf (tick overruns rerun, at most twice).
# Best: evaluation 59, mean path 2.25 cm, mean trajectory 8.83 cm. Date: 2026-12-17; wall time 5.0 min. Log: pd_compensated.json
name: pd_compensated
controller:
  kind: pd_compensated
  kp:
    boom: 24.456891
    arm: 10.031105
  kd:
    boom: 0.112468
    arm: 0.133351
  scale:
    boom: 1.0
    arm: 0.75
daemon: {}
tuning:
  objective_m: 0.11084
  path_m: 0.02251
  trajectory_m: 0.08833
  evaluation: 59
  budget: 60
  evaluations: 60
  machine_minutes: 107.48
  stopped: budget
  sampler: sobol
  seed: 0
  repeats: 1
  start: tuned
  machine: excavator-39t
  machine_digest: 4e14097d1898849a382704264a517b57371cd4569a32618bd728e68e348d863d
