# revnm-daemon configuration (the shipped default: the bench rig on this computer).
#
# Precedence, highest first: command line (--listen 0.0.0.0:47800) > environment
# (REVNM_DAEMON_LISTEN=0.0.0.0:47800) > this file > defaults. The `control` section is read
# from the file only; --task-preset simulation|experiment and --controller
# pd|pd_compensated|hybrid override its task and controller kind. Paths are relative to this file's folder. Unknown
# keys are errors. Check a config with: revnm-daemon --config FILE --print-config
# SIGHUP resets the supervisor (clears a latched fault, restarts the task after re-arming).

machine: excavator-39t        # shipped description name, or a path to a machine YAML
commissioning: null           # revnm-identify's file for this machine (derived defaults of
                              # start, checks, monitor, dead zone); null: the description's
learned: null                 # learned feedforward of this task and controller (JSON, from
                              # revnm-learn-pass over repeated passes); null: off
listen: 127.0.0.1:47800       # the controller's UDP address (PROTOCOL.md default port 47800)
cab: 127.0.0.1:47801          # the cab computer (or revnm-hil), where commands go
key_file: null                # HMAC key file (its bytes are the key, >= 16); null: no auth
watchdog: 0.25                # s without a valid state before holding (PROTOCOL.md)
arming_count: 20              # consecutive good states before drive (PROTOCOL.md: 20)
tick_budget: 0.02             # s of compute per tick; beyond it the tick is an overrun
tick_stall: period            # s of one tick that faults by itself (period: the sampling period)
overrun_limit: 3              # overruns within overrun_window ticks that are a fault; a
overrun_window: 20            # tick longer than the sampling period is a fault at once
model: default                # RevNM ONNX model (tools/export_onnx.py) for the hybrid controller:
                              # default (shipped for the machine), a path, or none
model_refresh: 2.0            # s between checks of the model file for a new deploy; 0: never
telemetry: null               # CSV path (one row per tick); DIR/ or auto (working folder):
                              # a new telemetry-<UTC time>-<epoch>.csv per run; null: none
epoch: random                 # random (PROTOCOL.md) or a fixed int for reproducible tests
log_level: info               # debug | info | warning | error (structlog JSON on stderr)
status_interval: 1.0          # s between systemd STATUS= updates

control:                      # revnm.control.ControlLoop.from_config
  task:
    kind: circle
    preset: simulation        # x = 6.80 + cos(0.2 pi t), y = -2.12 + sin(0.2 pi t), m
    laps: 2
  controller:
    kind: pd_compensated      # pd (manufacturer baseline) | pd_compensated (Deng, Yao, Ma 2017)
                              # | hybrid (RevNM eq 16-21 + PD: tuned gains in configs/tuned/)
    kp: {boom: 20.0, arm: 15.0}   # u per rad
    kd: {boom: 0.2, arm: 0.1}     # u per rad/s
    scale: {boom: 1.0, arm: 0.5}  # share of the dead zone compensated (arm load overruns)
    # Damping (revnm.control.damping; off by default, any kind): pressure_gain (command per
    # 100 bar of high-passed load pressure p_cap - A_rod/A_cap p_rod, one number or per joint),
    # pressure_cutoff (Hz, 0.5); hybrid only: disturbance_gain (u s/rad on the forward model's
    # unpredicted rate), disturbance_cutoff (Hz, 1); any kind: ki (u per rad s of integrated
    # error), integral_limit (its share of u, 0.2). Tuned variants: configs/tuned/*_damped.yaml
    # (pressure feedback), configs/tuned/*_contour.yaml (pressure feedback and ki).
    # Contour feedback (revnm.control.contour, any kind): contour_gain, contour_ki,
    # contour_limit; pd_compensated and hybrid: compensation_switch (0..1, where the dead-zone
    # inverse takes its side from: 0 the PD sum as in the paper, 1 the reference's direction)
    # and compensation_speed (rad/s, 0.005). Tuned variants: configs/tuned/*_contour.yaml
    # Supply-deficit feedforward (revnm.control.supply, any kind; needs the pressures):
    # supply_gain (command per 100 bar the supply stands below the chamber the joint must
    # fill, one number or per joint), supply_margin (Pa, 1e6), supply_limit (0.3),
    # supply_speed (rad/s, 0.005).
    # Moment-arm gain schedule (revnm.control.schedule, any kind; needs only the joints'
    # cylinder geometry): schedule_exponent (0..4, one number or per joint; 0 off): the
    # feedback's gain times (J(q_ref) / J(q_mid)) ^ exponent, J the cylinder's moment arm.
  # Optional sections, defaults documented in revnm.control: approach, limits, start, checks,
  # estimator and the motion monitor (stuck sensor or valve, failed pump: a latched fault):
  # monitor: {max_error: 0.15, error_time: 0.25, stall_time: 3.0, hard_command: 0.4,
  #           hard_stall_time: 0.6, stall_lead: 0.01}   # rad, s, s, |u|, s, rad
  #           (revnm.control.motion_monitor)
