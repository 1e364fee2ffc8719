# A closed-loop bench session as fast as the controller allows, on a lossy link:
#   revnm-hil --config hil/revnm_hil/configs/bench-lockstep.yaml --record out/run.npy
pacing: lockstep
lockstep_wait: 0.05          # s; well below the controller's 0.25 s watchdog
operator_enable: true
seed: 1
scenario: scenarios/lossy-link.yaml
