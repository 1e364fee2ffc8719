# Tuned pd controller (revnm_tools.tuning; rerun: tools/tune_gains.py pd --budget 60 --seed 0).
# Search: the starting point, 32 scrambled Sobol points (seed 0), then coordinate refinement (step 0.125, halving); the same for every controller.
# Budget: 60 closed-loop evaluations. Box: kp.boom [4, 100] log, kp.arm [3, 75] log, kd.boom [0.02, 2] log, kd.arm [0.01, 1] log.
# Objective: RMSE_path + RMSE_trajectory (eq 33, m), mean over the paths simulation_circle, experiment_circle; lockstep, nominal network, HIL seed 0; a run not reaching done counts +inf (tick overruns rerun, at most twice).
# Best: evaluation 56, mean path 2.45 cm, mean trajectory 8.03 cm. Date: 2026-12-14; wall time 3.8 min. Log: pd.json
name: pd
controller:
  kind: pd
  kp:
    boom: 38.716435
    arm: 19.560814
  kd:
    boom: 0.088916
    arm: 0.143922
daemon: {}
tuning:
  objective_m: 0.10477
  path_m: 0.02445
  trajectory_m: 0.08032
  evaluation: 56
  budget: 60
  seed: 0
