# Tuned pd controller (revnm_tools.tuning; rerun: tools/tune_gains.py pd --budget 60 --seed 0 --start tuned).
# Search: the starting point (tuned), 32 scrambled Sobol points (seed 0), then coordinate refinement (step 0.125, halving); the same for every controller.
# Budget: 60 closed-loop evaluations. Box: kp.boom [4, 100] log, kp.arm [3, 75] log, kd.boom [0.02, 2] log, kd.arm [0.01, 1] log.
# Objective: RMSE_path + RMSE_trajectory (eq 33, m), mean over the paths simulation_circle, experiment_circle; lockstep, nominal network, HIL seed 0; a run not reaching done counts +inf (tick overruns rerun, at most twice).
# Best: evaluation 38, mean path 2.40 cm, mean trajectory 8.10 cm. Date: 2026-12-15; wall time 5.2 min. Log: pd.json
name: pd
controller:
  kind: pd
  kp:
    boom: 38.716435
    arm: 19.560814
  kd:
    boom: 0.158117
    arm: 0.143922
daemon: {}
tuning:
  objective_m: 0.10497
  path_m: 0.02395
  trajectory_m: 0.08102
  evaluation: 38
  budget: 60
  seed: 0
  repeats: 1
  start: tuned
