# Tuned pd_compensated_contour controller (revnm_tools.tuning; rerun: tools/tune_gains.py pd_compensated_contour --budget 60 --seed 0 --start tuned).
# Search: the starting point (tuned), 32 scrambled Sobol points (seed 0), then coordinate refinement (step 0.125, halving); the same for every controller.
# Budget: 60 closed-loop evaluations. Box: ki.boom [0.3, 10] log, ki.arm [0.3, 10] log, compensation_switch.boom [0, 1], compensation_switch.arm [0, 1], contour_gain.boom [0.1, 20] log, contour_gain.arm [0.1, 20] log, contour_ki.* [0.5, 100] log, contour_limit.* [0.01, 0.2] log, kp.boom [4, 100] log, kp.arm [3, 75] log, kd.boom [0.02, 2] log, kd.arm [0.01, 1] log, scale.boom [0, 1], scale.arm [0, 1], pressure_gain.boom [0.01, 1] log, pressure_gain.arm [0.01, 1] log, pressure_cutoff.* [0.1, 2] log.
# Objective: RMSE_path + RMSE_trajectory (eq 33, m), mean over the paths simulation_circle, experiment_circle, lift_stroke, s_curve; lockstep, nominal network, HIL seed 0; a run not reaching done counts +inf (tick overruns rerun, at most twice).
# Best: evaluation 53, mean path 1.39 cm, mean trajectory 4.33 cm. Date: 2026-12-18; wall time 5.5 min. Log: pd_compensated_contour.json
name: pd_compensated_contour
controller:
  kind: pd_compensated
  ki:
    boom: 1.248537
    arm: 3.0
  compensation_switch:
    boom: 0.25
    arm: 0.0
  contour_gain:
    boom: 0.137124
    arm: 1.939227
  contour_ki:
    boom: 10.0
    arm: 10.0
  contour_limit:
    boom: 0.05
    arm: 0.05
  kp:
    boom: 71.129227
    arm: 24.565726
  kd:
    boom: 0.192485
    arm: 0.08196
  scale:
    boom: 0.683413
    arm: 0.721064
  pressure_gain:
    boom: 1.0
    arm: 0.411482
  pressure_cutoff:
    boom: 0.158208
    arm: 0.158208
daemon: {}
tuning:
  objective_m: 0.05711
  path_m: 0.01386
  trajectory_m: 0.04325
  evaluation: 53
  budget: 60
  evaluations: 60
  machine_minutes: 109.75
  stopped: budget
  sampler: sobol
  seed: 0
  repeats: 1
  start: tuned
  machine: excavator-39t
  machine_digest: 4e14097d1898849a382704264a517b57371cd4569a32618bd728e68e348d863d
