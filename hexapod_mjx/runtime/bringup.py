"""Staged bring-up of the runtime (deploy practice; the thesis's robot starts the same way).

Stages by tick, so a replay repeats them exactly: zero torque (drives enabled, no current: the
sensors are fresh and the encoders agree, `safety.Supervisor.check_start`) -> interpolate to home
(the home-pose hold of `controllers.stand`, its motor reference moved from the measured start to
the home pose and its static feed-forward faded in) -> stand (the hold at home) -> walk (the
thesis walking controller; the command ramps up from zero and the residual policy fades in).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import NamedTuple

from hexapod_mjx.params import Validated, param


class Stage(enum.IntEnum):
    """Bring-up stages (the per-tick log stores the number)."""

    ZERO_TORQUE = 0
    TO_HOME = 1
    STAND = 2
    WALK = 3
    SAFE = 4


@dataclass(frozen=True)
class BringUp(Validated):
    """Durations of the bring-up stages (carried in the bundle)."""

    zero_torque_seconds: float = param(
        0.02, unit="s", lo=0.0, lo_open=True, source="chosen", why="drives on at zero current: sensor checks"
    )
    to_home_seconds: float = param(
        1.0, unit="s", lo=0.0, lo_open=True, source="chosen", why="interpolation from the start pose to home"
    )
    stand_seconds: float = param(0.5, unit="s", lo=0.0, source="chosen", why="hold at home before walking")
    command_ramp_seconds: float = param(
        1.0, unit="s", lo=0.0, source="chosen", why="the walking command rises linearly from zero"
    )
    residual_fade_seconds: float = param(
        2.0, unit="s", lo=0.0, source="chosen", why="the residual policy's output fades in linearly"
    )

    def walk_start(self) -> float:
        """Time at which the walking controller takes over (s)."""
        return self.zero_torque_seconds + self.to_home_seconds + self.stand_seconds


class StagePoint(NamedTuple):
    """Where a tick is in the bring-up: the stage and its progress in [0, 1] (1 past the end)."""

    stage: Stage
    progress: float


def _ramp(elapsed: float, duration: float) -> float:
    return 1.0 if duration <= 0 else min(max(elapsed / duration, 0.0), 1.0)


def stage_at(time: float, bringup: BringUp) -> StagePoint:
    """The stage at a controller time (s since the first tick)."""
    t_home = bringup.zero_torque_seconds
    t_stand = t_home + bringup.to_home_seconds
    t_walk = bringup.walk_start()
    if time < t_home:
        return StagePoint(Stage.ZERO_TORQUE, _ramp(time, t_home))
    if time < t_stand:
        return StagePoint(Stage.TO_HOME, _ramp(time - t_home, bringup.to_home_seconds))
    if time < t_walk:
        return StagePoint(Stage.STAND, _ramp(time - t_stand, bringup.stand_seconds))
    return StagePoint(Stage.WALK, _ramp(time - t_walk, bringup.command_ramp_seconds))


def residual_fade(time: float, bringup: BringUp) -> float:
    """The residual's weight in [0, 1]: 0 before walking, then rising over `residual_fade_seconds`."""
    return _ramp(time - bringup.walk_start(), bringup.residual_fade_seconds)
