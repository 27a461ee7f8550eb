"""How well a robot follows a human: the angle between robot and human limb directions.

Both directions are taken in the retargeter's reference frame (torso-fixed), per segment of the
robot's ``[mapping]``. Frames where a joint that moves the segment sits at its limit are counted
separately: there the robot cannot follow, whatever the solver does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from choreo.human.skeleton import HumanMotion
from choreo.retarget.retargeter import Retargeter

LIMIT_TOLERANCE = 1e-3  # rad: a joint this close to a limit counts as stopped by it


@dataclass(frozen=True)
class LimbError:
    """Direction error of one segment over a motion: angles in degrees."""

    segment: str
    mean_deg: float  # over all frames
    free_mean_deg: float  # over frames where no joint of the segment is at a limit (nan if none)
    limited_mean_deg: float  # over frames where one is (nan if none)
    limited_fraction: float  # share of frames with a joint at a limit
    p95_deg: float

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and np.isnan(v) else (round(v, 3) if isinstance(v, float) else v))
                for k, v in self.__dict__.items()}


def limb_errors(retargeter: Retargeter, human: HumanMotion, angles: np.ndarray) -> list[LimbError]:
    """Per-segment direction error of ``angles`` (T, J) against ``human`` (same T)."""
    robot = retargeter.robot
    targets = retargeter.targets(human)
    dirs = retargeter.directions(angles)
    at_limit = (angles <= robot.lower + LIMIT_TOLERANCE) | (angles >= robot.upper - LIMIT_TOLERANCE)
    out = []
    for s in retargeter.segments:
        cos = np.clip(np.sum(dirs[s] * targets[s], axis=1), -1.0, 1.0)
        err = np.degrees(np.arccos(cos))
        joints = sorted(retargeter.turning[s])
        limited = at_limit[:, joints].any(axis=1) if joints else np.zeros(len(err), dtype=bool)
        out.append(LimbError(
            segment=s,
            mean_deg=float(err.mean()),
            free_mean_deg=float(err[~limited].mean()) if (~limited).any() else float("nan"),
            limited_mean_deg=float(err[limited].mean()) if limited.any() else float("nan"),
            limited_fraction=float(limited.mean()),
            p95_deg=float(np.percentile(err, 95)),
        ))
    return out


def human_from_robot(retargeter: Retargeter, angles: np.ndarray, segment_length_m: float = 0.3) -> HumanMotion:
    """A synthetic human (T frames) whose segment directions are the robot's at ``angles`` (T, J).

    Joints are chained from the robot's shoulder and hip points along the robot's segment
    directions, so retargeting it should give ``angles`` back (a round-trip check). Segments the
    robot does not map keep a fixed default direction.
    """
    from choreo.human.skeleton import JOINTS, assemble

    kin = retargeter.kin
    pts, _, _ = kin.forward(np.atleast_2d(angles))
    t = pts.shape[0]
    p = {n: pts[:, i] for i, n in enumerate(kin.point_names)}
    # Shoulders and hips stay where they are in the stand pose (the robot's reference frame) unless
    # a spine carries the shoulders; a point that swings with the arm would turn the human's torso.
    stand, _, _ = kin.forward(retargeter.robot.stand_pose[None])
    fixed = {n: np.repeat(stand[:, i], t, axis=0) for i, n in enumerate(kin.point_names)}
    dirs = retargeter.directions(angles)
    ref = retargeter.reference
    down, fwd_down = -ref[:, 2], 0.8 * ref[:, 0] - 0.6 * ref[:, 2]
    defaults = {"upper_arm": down, "forearm": down, "thigh": down, "shin": down, "foot": fwd_down, "head": ref[:, 2]}

    def seg_dir(name: str) -> np.ndarray:
        if name in dirs:
            return dirs[name]
        return np.broadcast_to(defaults[name.split("_", 1)[-1]], (t, 3))

    mapping = retargeter.mapping
    out: dict[str, np.ndarray] = {}
    if "torso" in mapping:
        out["pelvis"], out["neck"] = p[mapping["torso"][0]], p[mapping["torso"][1]]
    else:
        out["pelvis"] = np.zeros((t, 3))
        out["neck"] = np.broadcast_to(0.5 * ref[:, 2], (t, 3))
    out["head"] = out["neck"] + segment_length_m * seg_dir("head")
    for side in ("left", "right"):
        lateral = ref[:, 1] if side == "left" else -ref[:, 1]
        ua, th = f"{side}_upper_arm", f"{side}_thigh"
        shoulders = p if retargeter.torso_moves else fixed
        out[f"{side}_shoulder"] = shoulders[mapping[ua][0]] if ua in mapping else out["neck"] + 0.2 * lateral
        out[f"{side}_hip"] = fixed[mapping[th][0]] if th in mapping else out["pelvis"] + 0.1 * lateral
        out[f"{side}_elbow"] = out[f"{side}_shoulder"] + segment_length_m * seg_dir(ua)
        out[f"{side}_wrist"] = out[f"{side}_elbow"] + segment_length_m * seg_dir(f"{side}_forearm")
        out[f"{side}_knee"] = out[f"{side}_hip"] + segment_length_m * seg_dir(th)
        out[f"{side}_ankle"] = out[f"{side}_knee"] + segment_length_m * seg_dir(f"{side}_shin")
        out[f"{side}_toe"] = out[f"{side}_ankle"] + 0.5 * segment_length_m * seg_dir(f"{side}_foot")
    positions, estimated = assemble({k: np.asarray(v, dtype=float) for k, v in out.items()}, "robot pose")
    assert positions.shape[1] == len(JOINTS)
    return HumanMotion(positions, source=f"{retargeter.robot.name} forward kinematics", estimated=estimated)
