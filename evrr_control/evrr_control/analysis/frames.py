"""The filmstrip's frames of a recorded jump: crouch, burst, take-off, apex, touchdown.

Each frame is a time (from the burst start), the controller's phase then, the knee angle q2
and the torso's (hip's) height above the ground: what the renderer needs to pose the leg.
Source: /evrr/sim_truth (q2, hip_height, in_contact) when the bag has it; otherwise the motor
state through the kinematics, q2 from the encoder and the torso ballistic from the take-off
state (monitor.heights.predicted_track), so a real run gets a filmstrip too.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from evrr_msgs_py.jump import JumpPhase

from evrr_msgs_py import topics

from ..monitor.heights import predicted_track
from .jump_analysis import JumpAnalysis

FRAME_NAMES = ("crouch", "burst", "take-off", "apex", "touchdown")
TOUCHDOWN_SPEED = 2.0  # rad/s of knee flexion: the impact (jump_controller's touchdown_speed)


class FilmstripDataError(ValueError):
    """The bag lacks what a filmstrip needs; the message names it."""


@dataclass(frozen=True)
class Frame:
    name: str
    stamp_ns: int
    t_s: float  # from the burst start (the crouch)
    phase: str  # the controller's phase at that time ('' without /evrr/jump_phase)
    q2: float  # rad
    hip_height: float  # m above the ground
    foot_height: float  # m above the ground


@dataclass(frozen=True)
class Filmstrip:
    frames: list[Frame]
    source: str
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class _Track:
    stamps: np.ndarray
    q2: np.ndarray
    hip: np.ndarray
    foot: np.ndarray
    airborne: np.ndarray
    source: str


def _track(a: JumpAnalysis) -> _Track:
    leg = a.platform.leg
    if a.truth is not None:
        t = a.truth
        foot = t["hip_height"] - np.asarray(leg.hip_height(t["q2"]), dtype=float)
        return _Track(t["stamp_ns"], t["q2"], t["hip_height"], foot, ~t["in_contact"],
                      f"{topics.SIM_TRUTH.name} (q2, hip_height)")
    stamps = a.series["stamp_ns"]
    if not stamps.size:
        raise FilmstripDataError(
            f"the bag has neither {topics.SIM_TRUTH.name} (the knee angle q2 and the torso "
            f"height hip_height) nor {topics.MOTOR_STATE.name} (the knee angle through the "
            "kinematics): no leg to draw")
    to = a.takeoff
    if to is None or not np.isfinite(to.com_velocity):
        raise FilmstripDataError(
            f"no take-off in {topics.MOTOR_STATE.name} and no {topics.SIM_TRUTH.name}: the "
            "torso's height in flight is unknown (it needs the ground truth, or a take-off "
            "state to predict it from)")
    i_to = int(np.searchsorted(stamps, to.stamp_ns))
    # Touchdown: the ballistic CoM knows no ground (and no friction: it lands late), so take
    # the impact the encoder sees, after the apex the knee jolted into flexion (as the
    # controller's touchdown test), when there is one.
    apex_ns = to.stamp_ns + round(max(to.com_velocity, 0.0) / a.model.g * 1e9)
    jolt = np.nonzero((stamps > apex_ns) & (a.series["omega_j"] < -TOUCHDOWN_SPEED))[0]
    touchdown = int(stamps[jolt[0]]) if jolt.size else None
    track = predicted_track(leg, a.model.g, stamps, a.series["q2"], i_to, to.com_velocity,
                            touchdown)
    return _Track(stamps, a.series["q2"], track.hip, track.foot, track.foot > 0.0,
                  f"{topics.MOTOR_STATE.name} through the kinematics (q2 from the encoder, "
                  "the torso ballistic from the take-off state)")


def _phase_at(a: JumpAnalysis, stamp_ns: int) -> str:
    phase = ""
    for iv in a.intervals:
        if iv.start_ns <= stamp_ns:
            phase = iv.phase.value
    return phase


def filmstrip_frames(a: JumpAnalysis) -> Filmstrip:
    """The five frames of the bag's last jump (FilmstripDataError when it lacks the data)."""
    tr = _track(a)
    notes: list[str] = []
    bursts = [t.stamp_ns for t in a.transitions if t.phase == JumpPhase.BURST]
    if bursts:
        i_crouch = min(int(np.searchsorted(tr.stamps, bursts[-1])), tr.stamps.size - 1)
    else:
        notes.append("no burst transition: the crouch is the lowest torso before take-off")
        i_crouch = None
    after = np.nonzero(tr.airborne[i_crouch or 0:])[0]
    if not after.size:
        raise FilmstripDataError(f"no take-off in {tr.source}: the foot never leaves the "
                                 "ground, no jump to film")
    i_to = (i_crouch or 0) + int(after[0])
    if i_crouch is None:
        i_crouch = int(np.argmin(tr.hip[:i_to + 1]))
    landed = np.nonzero(~tr.airborne[i_to:])[0]
    i_td = i_to + int(landed[0]) if landed.size else None
    if i_td is None:
        notes.append("no touchdown in the data (the record ends in flight)")
    i_apex = i_to + int(np.argmax(tr.hip[i_to:i_td]))
    mid = (int(tr.stamps[i_crouch]) + int(tr.stamps[i_to])) // 2
    i_burst = i_crouch + int(np.argmin(np.abs(tr.stamps[i_crouch:i_to + 1] - mid)))
    t0 = int(tr.stamps[i_crouch])
    frames = []
    for name, i in zip(FRAME_NAMES, (i_crouch, i_burst, i_to, i_apex, i_td), strict=True):
        if i is None:
            continue
        stamp = int(tr.stamps[i])
        frames.append(Frame(name, stamp, (stamp - t0) * 1e-9, _phase_at(a, stamp),
                            float(tr.q2[i]), float(tr.hip[i]), float(max(tr.foot[i], 0.0))))
    return Filmstrip(frames, tr.source, notes)
