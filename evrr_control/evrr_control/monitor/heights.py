"""Jump height three ways (evrr_model.md §10), ROS-free: predicted and measured.

(a) H, the paper's (Eq. 19): the CoM's apex above its straight-leg height y_CoM,s;
(b) torso rise: the torso's (hip's) apex above its height at the crouched start (the burst);
(c) foot clearance: the foot's (ankle's) apex above the ground.

Predicted (the monitor, from the motor encoder alone): the CoM flies ballistically from its
take-off state (y_CoM(q2_to), v_to), track friction in flight ignored; the leg's pose in
flight is the encoder's q2, so a tuck counts; the track keeps the ankle under the hip, so
foot = y_ball - y_CoM,rel(q2) (never below the ground: a prediction below it means the foot
is still down) and hip = foot + h(q2).
Measured (analyze, from /evrr/sim_truth): the maxima of the recorded com_height and
hip_height, and of the foot height hip_height - h(q2) (the truth has no foot field; the plant
reports heights above the ground and the ankle sits h(q2) below the hip).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model.leg import Leg

NS = 1e-9
LABELS = {
    "height_m": "(a) H: CoM apex above its straight-leg height (the paper's)",
    "torso_rise_m": "(b) torso apex above its crouched start",
    "foot_clearance_m": "(c) foot apex clearance above the ground",
}


@dataclass(frozen=True)
class Heights:
    """The three heights [m] and the stamps of their apexes (None: not found)."""

    height_m: float = math.nan
    torso_rise_m: float = math.nan
    foot_clearance_m: float = math.nan
    com_apex_ns: int | None = None
    torso_apex_ns: int | None = None
    foot_apex_ns: int | None = None


@dataclass(frozen=True)
class LegTrack:
    """Where the leg is at each sample: foot and hip height above the ground [m], and the
    sample indices of take-off and touchdown (None: not in the data)."""

    foot: np.ndarray
    hip: np.ndarray
    i_takeoff: int | None
    i_touchdown: int | None


def predicted_track(leg: Leg, g: float, stamps_ns: np.ndarray, q2: np.ndarray,
                    i_takeoff: int | None, v_takeoff: float,
                    touchdown_ns: int | None = None) -> LegTrack:
    """The leg's pose from the encoder: on the ground before take-off, the ballistic CoM
    from take-off until it brings the foot back to the ground (after the CoM apex) or until
    touchdown_ns (a touchdown detected otherwise, e.g. the controller's), then on the ground
    again."""
    q2 = np.asarray(q2, dtype=float)
    hip_rel = np.asarray(leg.hip_height(q2), dtype=float)
    foot = np.zeros(q2.shape)
    i_td = None
    if i_takeoff is not None and math.isfinite(v_takeoff) and q2.size:
        tau = (np.asarray(stamps_ns[i_takeoff:], dtype=np.int64) - int(stamps_ns[i_takeoff])) * NS
        y_ball = float(leg.com_height(q2[i_takeoff])) + v_takeoff * tau - 0.5 * g * tau * tau
        raw = y_ball - np.asarray(leg.com_height(q2[i_takeoff:]), dtype=float)
        # Touchdown: the first sample after the CoM apex whose foot would be below ground.
        landed = (tau > max(v_takeoff, 0.0) / g) & (raw <= 0.0)
        if touchdown_ns is not None:
            landed |= np.asarray(stamps_ns[i_takeoff:], dtype=np.int64) >= touchdown_ns
        down = np.nonzero(landed)[0]
        end = int(down[0]) if down.size else raw.size
        foot[i_takeoff:i_takeoff + end] = np.maximum(raw[:end], 0.0)
        i_td = i_takeoff + end if down.size else None
    return LegTrack(foot, foot + hip_rel, i_takeoff, i_td)


def crouch_index(track_hip: np.ndarray, i_start: int | None, i_takeoff: int | None) -> int:
    """The crouched start: the burst's first sample; without one, the lowest hip before
    take-off (the deepest crouch)."""
    if i_start is not None:
        return i_start
    stop = (i_takeoff + 1) if i_takeoff is not None else track_hip.size
    return int(np.argmin(track_hip[:max(stop, 1)]))


def predict_heights(leg: Leg, g: float, stamps_ns: np.ndarray, q2: np.ndarray,
                    i_start: int | None, i_takeoff: int | None, v_takeoff: float,
                    height_m: float) -> Heights:
    """(b) and (c) from the encoder's pose and the ballistic CoM; (a) is the monitor's H
    (given). NaN when the samples do not reach the CoM's apex (its pose there unknown)."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    if i_takeoff is None or not math.isfinite(v_takeoff) or not stamps.size:
        return Heights(height_m=height_m)
    t_apex_ns = int(stamps[i_takeoff]) + round(max(v_takeoff, 0.0) / g / NS)
    com_apex = t_apex_ns if math.isfinite(height_m) else None
    if stamps[-1] < t_apex_ns:
        return Heights(height_m=height_m, com_apex_ns=com_apex)
    track = predicted_track(leg, g, stamps, q2, i_takeoff, v_takeoff)
    i0 = crouch_index(track.hip, i_start, i_takeoff)
    end = track.i_touchdown if track.i_touchdown is not None else stamps.size
    window = slice(i_takeoff, max(end, i_takeoff + 1))
    i_hip = i_takeoff + int(np.argmax(track.hip[window]))
    i_foot = i_takeoff + int(np.argmax(track.foot[window]))
    return Heights(height_m, float(track.hip[i_hip] - track.hip[i0]),
                   float(track.foot[i_foot]), com_apex, int(stamps[i_hip]), int(stamps[i_foot]))


def measure_heights(leg: Leg, stamps_ns: np.ndarray, q2: np.ndarray, com: np.ndarray,
                    hip: np.ndarray, in_contact: np.ndarray, start_ns: int | None,
                    end_ns: int | None) -> Heights:
    """The three apexes in recorded ground truth between start_ns (the burst; None: the
    record's start, the crouch then being the lowest hip before take-off) and end_ns."""
    stamps = np.asarray(stamps_ns, dtype=np.int64)
    keep = np.ones(stamps.shape, bool)
    if start_ns is not None:
        keep &= stamps >= start_ns
    if end_ns is not None:
        keep &= stamps <= end_ns
    idx = np.nonzero(keep)[0]
    if not idx.size:
        return Heights()
    q, c, h = (np.asarray(a, dtype=float)[idx] for a in (q2, com, hip))
    foot = h - np.asarray(leg.hip_height(q), dtype=float)
    flying = np.nonzero(~np.asarray(in_contact, dtype=bool)[idx])[0]
    i_to = int(flying[0]) if flying.size else None
    i0 = crouch_index(h, 0 if start_ns is not None else None, i_to)
    ic, ih, i_f = int(np.argmax(c)), int(np.argmax(h)), int(np.argmax(foot))
    s = stamps[idx]
    return Heights(float(c[ic] - leg.com_height_straight), float(h[ih] - h[i0]),
                   float(max(foot[i_f], 0.0)), int(s[ic]), int(s[ih]), int(s[i_f]))


# --------------------------------------------------------------------------- the paper's 63 cm
PAPER_HEIGHT_M = 0.63  # evrr_model.md §7: "63 cm vertical jump", the quantity not said
PAPER_JOINT_SPEED = 15.0  # rad/s, the paper's measured peak joint speed (§7)


@dataclass(frozen=True)
class PaperHeightCheck:
    """What the paper's 63 cm would need at take-off, read as each height in turn."""

    stroke_m: float  # the torso's rise in stance, crouch to take-off: part of (b) only
    joint_speed_rad_s: dict[str, float]  # knee speed at take-off for 63 cm as (a), (b), (c)


def paper_height_check(leg: Leg, g: float, q2_0: float, q2_takeoff: float,
                       height_m: float = PAPER_HEIGHT_M) -> PaperHeightCheck:
    """The knee speed at take-off (q2_takeoff, foot on the ground) that makes height_m the
    paper's H (a), the torso's rise from the crouch at q2_0 (b) or the foot's clearance (c),
    the leg held at its take-off angle in flight (a tuck adds a few cm to (c) alone)."""
    y_to = float(leg.com_height(q2_takeoff))
    stroke = float(leg.hip_height(q2_takeoff) - leg.hip_height(q2_0))
    rise = {"a": height_m + leg.com_height_straight - y_to, "b": height_m - stroke,
            "c": height_m}  # the CoM's flight rise v^2 / 2g each reading needs
    jac = float(leg.com_jacobian(q2_takeoff))
    speed = {k: math.sqrt(2.0 * g * max(r, 0.0)) / jac for k, r in rise.items()}
    return PaperHeightCheck(stroke, speed)
