"""The controller's sans-IO control layer: trajectories, controllers, limits, supervisor.

Nothing here imports asyncio, socket, onnxruntime or torch, or reads a clock: time is the
states' sample time ``t`` (s), passed in. Modules, one job each:

    trajectory   Reference, the Trajectory protocol, tasks (circles, lines, splines), approach
                 segments, soft-limit checks, tasks from config
    clock        TrajectoryClock: trajectory time on sample times, pause/resume, no catch-up
    estimation   Measurement, DerivativeEstimator (causal Savitzky-Golay), MeasurementFilter
    controllers  Controller protocol, ControlOutput, PDController, DeadZoneCompensatedPD
    limits       CommandLimiter: soft joint limits, saturation, slew rate, resume rule
    start_logic  StartLogic: swashplate start ("commanded but not moving"), StartTimeout
    checks       SensorChecker: plausibility of each measurement (the SensorFault input)
    motion_monitor  MotionMonitor: the machine follows its command (the MotionFault input)
    overrun      OverrunMonitor: when a late tick is a fault (the TickOverrun input)
    supervisor   Supervisor: the transition table (h11 style), command mode per tick
    loop         ControlLoop: all of the above per accepted state, for the daemon's shell
"""

from revnm.control.checks import CheckLimits, SensorChecker
from revnm.control.clock import PauseReason, TrajectoryClock
from revnm.control.controllers import (
    PAPER_GAINS,
    Controller,
    ControlOutput,
    DeadZoneCompensatedPD,
    DeadZoneParams,
    PDController,
    PDGains,
    controller_from_config,
    gains_from_paper,
    joint_directions,
    smooth_dead_zone_inverse,
)
from revnm.control.estimation import DerivativeEstimator, Measurement, MeasurementFilter
from revnm.control.limits import CommandLimiter, LimitedCommand, soft_limit_scale
from revnm.control.loop import ControlLoop, LoopSettings, TickResult
from revnm.control.motion_monitor import MotionLimits, MotionMonitor
from revnm.control.overrun import OverrunMonitor, OverrunPolicy, OverrunVerdict
from revnm.control.start_logic import StartConfig, StartLogic, StartPhase, StartStatus
from revnm.control.supervisor import (
    TABLE,
    Input,
    ModelFault,
    MotionFault,
    Ready,
    Reset,
    SensorFault,
    StartTimeout,
    State,
    StateReceived,
    Supervisor,
    SupervisorError,
    TaskFinished,
    TickOverrun,
    Transition,
    table_dot,
    table_markdown,
    transition_rows,
)
from revnm.control.trajectory import (
    EXPERIMENT_CIRCLE,
    SIMULATION_CIRCLE,
    ApproachLimits,
    CartesianSplineTask,
    CircleTask,
    JointSplineTask,
    LineTask,
    QuinticApproach,
    Ramped,
    Reference,
    Sequence,
    TaskError,
    TimeShifted,
    Trajectory,
    check_trajectory,
    experiment_circle,
    joint_reference_from_tip,
    plan_approach,
    resume_plan,
    simulation_circle,
    task_from_config,
    with_approach,
)

__all__ = [
    "EXPERIMENT_CIRCLE",
    "PAPER_GAINS",
    "SIMULATION_CIRCLE",
    "TABLE",
    "ApproachLimits",
    "CartesianSplineTask",
    "CheckLimits",
    "CircleTask",
    "CommandLimiter",
    "ControlLoop",
    "ControlOutput",
    "Controller",
    "DeadZoneCompensatedPD",
    "DeadZoneParams",
    "DerivativeEstimator",
    "Input",
    "JointSplineTask",
    "LimitedCommand",
    "LineTask",
    "LoopSettings",
    "Measurement",
    "MeasurementFilter",
    "ModelFault",
    "MotionFault",
    "MotionLimits",
    "MotionMonitor",
    "OverrunMonitor",
    "OverrunPolicy",
    "OverrunVerdict",
    "PDController",
    "PDGains",
    "PauseReason",
    "QuinticApproach",
    "Ramped",
    "Ready",
    "Reference",
    "Reset",
    "SensorChecker",
    "SensorFault",
    "Sequence",
    "StartConfig",
    "StartLogic",
    "StartPhase",
    "StartStatus",
    "StartTimeout",
    "State",
    "StateReceived",
    "Supervisor",
    "SupervisorError",
    "TaskError",
    "TaskFinished",
    "TickOverrun",
    "TickResult",
    "TimeShifted",
    "Trajectory",
    "TrajectoryClock",
    "Transition",
    "check_trajectory",
    "controller_from_config",
    "experiment_circle",
    "gains_from_paper",
    "joint_directions",
    "joint_reference_from_tip",
    "plan_approach",
    "resume_plan",
    "simulation_circle",
    "smooth_dead_zone_inverse",
    "soft_limit_scale",
    "table_dot",
    "table_markdown",
    "task_from_config",
    "transition_rows",
    "with_approach",
]
