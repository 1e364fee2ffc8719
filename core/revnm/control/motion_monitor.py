"""Is the machine moving as commanded? The supervisor's ``MotionFault`` input (sans-IO).

Some faults leave every measurement plausible: a stuck angle sensor (the cab cannot tell, the
plausibility checks see a joint at rest), a valve spool stuck open or closed, a failed pump.
They show in the motion instead: the reference runs away from the measured joint, or a joint
commanded beyond its dead zone does not move in the commanded direction. While RUNNING, per
joint, the monitor faults when

==============  ======================================================================  ======
check           fails when                                                              default
==============  ======================================================================  ======
tracking error  |q_ref - q| > ``max_error`` rad for ``error_time`` s in a row            0.15 rad,
                                                                                        0.25 s
stall           commanded and not moving as commanded (the start logic's ``waiting``)   3.0 s,
                while more than ``stall_lead`` rad from the reference, for               0.01 rad
                ``stall_time`` s in a row while FOLLOWING (STARTING has its own
                timeout)
hard stall      the same with the applied command at least ``hard_command`` (|u|) for   0.4,
                ``hard_stall_time`` s in a row                                          0.6 s
==============  ======================================================================  ======

Why these values (``tools/evaluate.py`` runs of PD, PD with compensation and the hybrid on
four paths, clean and with 5 % loss, 24 runs; measured with ``revnm-monitor-margins``): the
largest joint error while following was 0.054 rad (a third of ``max_error``); the longest
stall while following 1.55 s (the boom, PD with compensation on the line path: held just
beyond its dead zone against gravity at almost no speed), but with |u| >= 0.4 never longer
than 0.20 s (valve lag and a direction change): a valve opened that far moves its joint
unless something is broken. ``stall_lead``: a joint within 10 mrad of its reference is where
the controller wants it, whatever its command: at the end of a rest-to-rest stroke the 39 t's
boom sat 6 mrad short of its reference, held beyond its dead zone (u ~ 0.2) against its load
but short of its breakaway, creeping at 2-5 mrad/s, for over 3 s (the contour hybrid on a
ramp stroke, 2.7 m in 8 s, rising boom), and the stall check alone tripped a healthy machine;
a joint that is stuck falls behind a moving reference by 10 mrad within a second at the
slowest joint rates the tasks drive (grading's boom, ~0.01 rad/s), and is then judged as
before. A stuck angle sensor shows as a hard stall (the controller opens
the valve fully while the reading stands still; the tracking error can stay small where the
reference turns); a failed pump as a tracking error. What the monitor cannot see: a sensor
that is wrong but moves plausibly (an offset), which the controller tracks as truth.

These defaults are the 39 t bench's; with a commissioning file they are derived per machine
(:mod:`revnm.control.derived`: stall times from the measured start delays, ``hard_command``
beyond the measured breakaway, ``max_error`` from the rate at full command).

Real-time path: :meth:`MotionMonitor.update` (a few vector comparisons; the message string is
built only when a check fails).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from revnm.config import Section
from revnm.control._floats import floats
from revnm.control.start_logic import StartPhase, StartStatus
from revnm.control.supervisor import MotionFault

__all__ = ["MotionLimits", "MotionMonitor"]

FloatArray = np.ndarray


@dataclass(frozen=True)
class MotionLimits:
    """max_error, stall_lead: rad; error_time, stall_time, hard_stall_time: s; hard_command:
    command units (see the module docstring)."""

    max_error: float = 0.15
    error_time: float = 0.25
    stall_time: float = 3.0
    hard_command: float = 0.4
    hard_stall_time: float = 0.6
    stall_lead: float = 0.01

    def __post_init__(self) -> None:
        if not (
            self.max_error > 0.0
            and 0.0 <= self.stall_lead < self.max_error
            and self.error_time >= 0.0
            and 0.0 < self.hard_stall_time <= self.stall_time
            and 0.0 < self.hard_command <= 1.0
        ):
            raise ValueError(f"invalid motion limits {self}")

    @classmethod
    def from_config(cls, sec: Section, defaults: MotionLimits | None = None) -> MotionLimits:
        """Read the section; keys left out keep `defaults` (the machine's derived values,
        :func:`revnm.control.derived.derive_defaults`; None: this class's defaults)."""
        d = defaults or cls()
        out = cls(
            max_error=sec.number("max_error", d.max_error, gt=0.0),
            error_time=sec.number("error_time", d.error_time, ge=0.0),
            stall_time=sec.number("stall_time", d.stall_time, gt=0.0),
            hard_command=sec.number("hard_command", d.hard_command, gt=0.0, le=1.0),
            hard_stall_time=sec.number("hard_stall_time", d.hard_stall_time, gt=0.0),
            stall_lead=sec.number("stall_lead", d.stall_lead, ge=0.0),
        )
        sec.done()
        return out


class MotionMonitor:
    """See the module docstring. `joints`: names, for the fault's message.

    ``peaks``: per joint, the largest |q_ref - q| (rad) and the longest stall and hard stall
    (s, as compared with the limits) seen since construction or :meth:`clear_peaks`, not
    forgotten by :meth:`reset`: how close normal runs come to the limits
    (:mod:`revnm_tools.monitor_margins`).
    """

    def __init__(self, joints: Sequence[str], limits: MotionLimits | None = None) -> None:
        self.joints = tuple(joints)
        self.limits = limits or MotionLimits()
        self.reset()
        self.clear_peaks()

    def clear_peaks(self) -> None:
        n = len(self.joints)
        # Python floats, updated per joint by the tick (peaks: as arrays)
        self._peaks = {"error": [0.0] * n, "stall": [0.0] * n, "hard_stall": [0.0] * n}

    @property
    def peaks(self) -> dict[str, FloatArray]:
        """{"error", "stall", "hard_stall"}: (n,) arrays of the peaks (fresh copies)."""
        return {name: np.array(values) for name, values in self._peaks.items()}

    def reset(self) -> None:
        """Forget the history (on entering RUNNING: a new start or a resume)."""
        n = len(self.joints)
        # per joint, the sample time each run began (NaN: inactive); floats for the scalar loop
        self._error_since = [math.nan] * n
        self._stall_since = [math.nan] * n
        self._hard_since = [math.nan] * n

    def update(
        self, t: float, lead: FloatArray, start: StartStatus, u_applied: FloatArray
    ) -> MotionFault | None:
        """One RUNNING tick at sample time t (s): the reference's lead q_ref - q (rad), the
        start logic's status of this tick and the cab's applied command. Real-time path
        (per joint in Python floats, one loop: the same comparisons and differences as on
        arrays)."""
        lim = self.limits
        max_error, hard_command, stall_lead = lim.max_error, lim.hard_command, lim.stall_lead
        leads, u_list = floats(lead), floats(u_applied)
        if start.phase is StartPhase.FOLLOWING:
            waiting = np.asarray(start.waiting, dtype=bool).tolist()
        else:
            waiting = [False] * len(leads)
        error_for, stall_for, hard_for = [], [], []
        error_since, stall_since, hard_since = (
            self._error_since,
            self._stall_since,
            self._hard_since,
        )
        peaks = self._peaks
        peak_error, peak_stall, peak_hard = peaks["error"], peaks["stall"], peaks["hard_stall"]
        nan, isnan = math.nan, math.isnan
        for i, (x, stalled, u) in enumerate(zip(leads, waiting, u_list, strict=True)):
            e = abs(x)
            # the runs (their start time, NaN: inactive): error beyond max_error, stalled,
            # stalled at a hard command
            if not e > max_error:
                error_since[i] = nan
            elif isnan(error_since[i]):
                error_since[i] = t
            if not (stalled and e > stall_lead):
                stall_since[i] = nan
            elif isnan(stall_since[i]):
                stall_since[i] = t
            if not (stalled and abs(u) >= hard_command):
                hard_since[i] = nan
            elif isnan(hard_since[i]):
                hard_since[i] = t
            sf, hf = t - stall_since[i], t - hard_since[i]
            error_for.append(t - error_since[i])
            stall_for.append(sf)
            hard_for.append(hf)
            # np.fmax: a NaN (inactive) never replaces a peak
            if e > peak_error[i] or isnan(peak_error[i]):
                peak_error[i] = e
            if sf > peak_stall[i] or isnan(peak_stall[i]):
                peak_stall[i] = sf
            if hf > peak_hard[i] or isnan(peak_hard[i]):
                peak_hard[i] = hf
        j = _first_max_at_least(error_for, lim.error_time)
        if j is not None:
            return MotionFault(
                f"{self.joints[j]} tracking error {float(lead[j]):+.3f} rad beyond "
                f"{lim.max_error} rad for {error_for[j]:.2f} s"
            )
        j = _first_max_at_least(hard_for, lim.hard_stall_time)
        if j is not None:
            return MotionFault(
                f"{self.joints[j]} commanded at |u| >= {lim.hard_command} but not moving for "
                f"{hard_for[j]:.2f} s"
            )
        j = _first_max_at_least(stall_for, lim.stall_time)
        if j is not None:
            return MotionFault(
                f"{self.joints[j]} commanded but not moving for {stall_for[j]:.2f} s"
            )
        return None


def _first_max_at_least(values: list[float], limit: float) -> int | None:
    """The index of the largest of ``values`` (NaN: inactive, ignored; the first of equal
    ones, as np.nanargmax) when any is >= ``limit``, else None."""
    best = None
    for i, v in enumerate(values):
        if v >= limit and (best is None or v > values[best]):  # NaN compares False
            best = i
    return best
