"""Direction-matching retargeting of a human dance onto any robot with a ``[mapping]``.

For each human segment the robot maps (``robot.toml`` ``[mapping]``: segment -> [from, to] robot
bodies or sites) the robot's segment direction is matched to the human's, both expressed in a
torso-fixed reference frame, so the result does not depend on body size (scale-free) nor on
where the dancer stands or faces. Robot joints are grouped by the segments they move (the NAO's
two legs form one group because RHipYawPitch follows LHipYawPitch); each group is solved over
the whole trajectory by projected Gauss-Newton with

* per frame: sum over segments of w_s |d_s(q_t) - h_s(t)|^2 + posture |q_t - q_stand|^2,
* across frames: a velocity and an acceleration penalty (:mod:`choreo.retarget.smoothing`),
* joint limits: box constraints (clamping, with the joints at a limit pinned in the next step).

The solve starts on every ``restart_step``-th frame from several start poses (the stand pose and
fixed random ones), keeps one solution branch per joint group with a Viterbi pass, refines it on
every ``coarse_step``-th frame and then on all frames. Balance is **not** considered: this is the
paper's "Direct" baseline. docs/retargeting.md explains each choice with measurements.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from choreo.errors import RobotConfigError
from choreo.human.skeleton import FPS, SEGMENTS, HumanMotion, frame_from_up_left, unit
from choreo.motion.trajectory import Trajectory
from choreo.retarget.kinematics import RobotKinematics
from choreo.retarget.smoothing import smoothed_step, temporal_diagonals
from choreo.robot.model import Robot, spans_full_turn

#: Default weight per segment kind. Distal segments weigh less: when a joint limit stops the
#: robot (NAO's elbow bends 88 deg, a dancer's up to 150 deg), the upper arm keeps its direction
#: instead of both segments sharing the error (docs/retargeting.md, "Weights").
DEFAULT_WEIGHTS = {"upper_arm": 1.0, "thigh": 1.0, "torso": 1.0, "head": 1.0,
                   "forearm": 0.3, "shin": 0.5, "foot": 0.3, "sole": 1.0}
SOLE_SEGMENTS = {f"{side}_sole": f"{side}_foot" for side in ("left", "right")}
"""Virtual segments: the up axis of each foot, whose target is the floor's normal (feet flat).

The dancer's heel -> toe line fixes the foot's pitch but not its roll about that line, which the
solver would otherwise spend on mimicking toe-out (NAO rolled its ankles by 0.42 rad std on the
Tang dances). A robot stands only on a flat sole, so the sole's normal is asked to stay vertical;
the foot segment's lower weight still lets the foot pitch where the dancer rises on the toes."""
SOLE_LENGTH_M = 0.05
FULL_TURN_CHOICE_POSTURE = 0.1
"""The branch choice's pull to the stand pose (per rad^2) on a joint without real limits, 200 times the
others' (:attr:`RetargetOptions.choice_posture`): there a branch half a turn away fits about as well
(OP3's left shoulder danced at 0.9 pi, its right near the stand; with this pull both stay near it, the
upper-arm errors 9.7 and 8.5 deg instead of 16.7 and 10.6 on DANCE_C_4's first 20 s)."""
RETARGET_VERSION = 3
"""Changes when the retargeter gives other angles for the same inputs (2: :func:`dance_limits`, 3:
:data:`FULL_TURN_CHOICE_POSTURE`);
part of the prepared-data cache's key (:func:`choreo.training.data.prepared_cache_dir`)."""
FULL_TURN_REACH = {"legs": 0.75 * np.pi, "rest": 0.9 * np.pi}
"""rad from the stand pose a joint without real limits may turn (:func:`dance_limits`): a leg joint
no more than a deep knee bend (135 deg), so a leg cannot turn over (half a turn); a shoulder reaches overhead."""


@dataclass(frozen=True)
class RetargetOptions:
    """Solver settings. Weights are per unit of direction error (rad^-2 near the optimum)."""

    iterations: int = 4  # Gauss-Newton steps on all frames
    coarse_iterations: int = 10  # Gauss-Newton steps on every coarse_step-th frame first
    coarse_step: int = 4
    lambda_vel: float = 1.0  # weight of |q_{t+1} - q_t|^2 (rad per frame)
    lambda_acc: float = 50.0  # weight of |q_{t+1} - 2 q_t + q_{t-1}|^2: a ~6 Hz low-pass
    posture: float = 1e-3  # pull towards the stand pose; only decides otherwise free joints
    unseen_posture: float = 0.5  # pull of joints no segment sees at the stand pose (NAO's HeadYaw)
    unseen_below: float = 0.1  # such a joint turns every segment by less than this (rad per rad, weighted)
    damping: float = 1e-3  # Levenberg damping added to the diagonal
    max_step: float = 0.6  # rad: largest change of one joint per Gauss-Newton step and frame
    blend_in_s: float = 0.0  # blend from the stand pose over the first seconds (0: none)
    restarts: int = 12  # start poses tried per restart frame (the stand pose + random ones); 0: stand only
    restart_step: int = 16  # the restarts run on every restart_step-th frame (6.25 per second)
    restart_iterations: int = 6
    switch_cost: float = 0.5  # cost per rad^2 of joint change between restart frames beyond switch_slack
    switch_slack: float = 0.5  # rad of change between restart frames (0.16 s) that costs nothing
    choice_posture: float = 5e-4  # cost of |q - q_stand|^2 when choosing: joints no segment sees stay home
    segment_weights: dict[str, float] = field(default_factory=dict)  # overrides DEFAULT_WEIGHTS


@dataclass(frozen=True)
class JointGroup:
    """Robot joints solved together, and the segments (targets) they move."""

    joints: tuple[int, ...]
    segments: tuple[str, ...]


class Retargeter:
    """Retargets human motions onto one robot. Build once per robot, call :meth:`solve` per motion."""

    def __init__(self, robot: Robot, options: RetargetOptions | None = None) -> None:
        self.robot = robot
        self.options = options or RetargetOptions()
        mapping = {k: v for k, v in robot.config.mapping.items() if k in SEGMENTS}
        if not mapping:
            raise RobotConfigError(
                f"robot {robot.name} has no [mapping] of human segments in robot.toml; add e.g. "
                "left_upper_arm = [shoulder_body, elbow_body] (segments: " + ", ".join(SEGMENTS) + ")"
            )
        self.mapping = mapping
        self.lower, self.upper = dance_limits(robot)  # (J,) rad: the robot's, or a dancer's reach
        self.choice_weights = np.where(spans_full_turn(robot.lower, robot.upper), max(self.options.choice_posture, FULL_TURN_CHOICE_POSTURE),
                                       self.options.choice_posture)  # (J,) the branch choice's pull home
        points = [p for pair in mapping.values() for p in pair]
        weights = {s: self.options.segment_weights.get(s, DEFAULT_WEIGHTS.get(s.split("_", 1)[-1], 1.0))
                   for s in (*SEGMENTS, *SOLE_SEGMENTS)}
        up = self._world_up_in_root()
        soles = {sole: mapping[foot][1] for sole, foot in SOLE_SEGMENTS.items()
                 if foot in mapping and weights[sole] > 0}  # sole -> the foot's toe point
        self.kin = RobotKinematics(robot, points, derived={f"{sole}_up": (toe, SOLE_LENGTH_M * up)
                                                           for sole, toe in soles.items()})
        pairs = {**mapping, **{sole: (toe, f"{sole}_up") for sole, toe in soles.items()}}
        self._seg_points = {s: (self.kin.point_index(a), self.kin.point_index(b)) for s, (a, b) in pairs.items()}
        self.turning = self._turning_joints()
        self.segments = tuple(s for s in (*SEGMENTS, *soles) if s in pairs and self.turning[s])
        self.groups = _group(self.segments, self.turning)
        self.weights = {s: weights[s] for s in self.segments}
        self.torso_moves = "torso" in self.segments
        self.reference = self._robot_reference()
        self.posture = self._posture_weights()

    def _turning_joints(self) -> dict[str, set[int]]:
        """Robot joints that change each mapped segment's direction (numerically, at a few poses)."""
        robot = self.robot
        rng = np.random.default_rng(0)
        poses = np.vstack([np.clip(robot.stand_pose, robot.lower, robot.upper),
                           rng.uniform(robot.lower, robot.upper, size=(4, robot.dof))])
        pts, origins, axes = self.kin.forward(poses)
        cols = list(range(robot.dof))
        out = {}
        for s, (a, b) in self._seg_points.items():
            diff = pts[:, b] - pts[:, a]
            length = np.maximum(np.linalg.norm(diff, axis=1), 1e-9)
            d = diff / length[:, None]
            jac = (self.kin.point_jacobians(pts, origins, axes, b, cols)
                   - self.kin.point_jacobians(pts, origins, axes, a, cols))
            jac = jac - d[:, :, None] * (d[:, :, None] * jac).sum(axis=1)[:, None, :]
            out[s] = {j for j in cols if np.abs(jac[:, :, j]).max() > 1e-9 * max(1.0, float(length.max()))}
        return out

    def _posture_weights(self) -> np.ndarray:
        """Pull (J,) towards the stand pose: :attr:`RetargetOptions.unseen_posture` for joints that
        barely turn any segment at the stand pose, whose angle the targets cannot tell; else ``posture``."""
        stand = np.clip(self.robot.stand_pose, self.robot.lower, self.robot.upper)[None]
        pts, origins, axes = self.kin.forward(stand)
        cols = list(range(self.robot.dof))
        seen = np.zeros(self.robot.dof)
        for s in self.segments:
            a, b = self._seg_points[s]
            diff = pts[:, b] - pts[:, a]
            length = max(float(np.linalg.norm(diff)), 1e-9)
            d = diff / length
            jac = (self.kin.point_jacobians(pts, origins, axes, b, cols)
                   - self.kin.point_jacobians(pts, origins, axes, a, cols))
            jac = (jac - d[:, :, None] * (d[:, :, None] * jac).sum(axis=1)[:, None, :]) / length
            seen = np.maximum(seen, np.sqrt(self.weights[s]) * np.linalg.norm(jac[0], axis=0))
        opts = self.options
        return np.where(seen < opts.unseen_below, opts.posture + opts.unseen_posture, opts.posture)

    # --- frames ------------------------------------------------------------------------------
    def _robot_reference(self) -> np.ndarray:
        """Rotation (3, 3): columns = forward, left, up of the robot's reference frame, in the root frame."""
        pts, _, _ = self.kin.forward(self.robot.stand_pose[None])
        p = {name: pts[0, i] for i, name in enumerate(self.kin.point_names)}

        def seg(name: str) -> np.ndarray | None:
            if name not in self.mapping:
                return None
            a, b = self.mapping[name]
            return p[b] - p[a]

        lines = []
        pairs = [("left_thigh", "right_thigh")] if self.torso_moves else [
            ("left_upper_arm", "right_upper_arm"), ("left_thigh", "right_thigh")]
        for left, right in pairs:
            if left in self.mapping and right in self.mapping:
                lines.append(p[self.mapping[left][0]] - p[self.mapping[right][0]])
        if not lines:
            raise RobotConfigError(
                f"robot {self.robot.name}: [mapping] needs a left and right pair (upper arms or thighs) "
                "to find the robot's left; add them to robot.toml"
            )
        left = unit(np.sum(lines, axis=0))
        torso = seg("torso")
        if self.torso_moves or torso is None:
            up = self._world_up_in_root()
        else:
            up = torso
        return frame_from_up_left(up, left)

    def _world_up_in_root(self) -> np.ndarray:
        """World z in the root body frame, in the stand pose (MuJoCo)."""
        rot = self.robot.stand_data.xmat[1].reshape(3, 3)  # body 1: the root body under <worldbody>
        return rot.T @ np.array([0.0, 0.0, 1.0])

    def human_frame(self, human: HumanMotion) -> np.ndarray:
        """The human reference frame (T, 3, 3) that corresponds to :attr:`reference`."""
        return human.heading_frame() if self.torso_moves else human.torso_frame()

    def targets(self, human: HumanMotion) -> dict[str, np.ndarray]:
        """Target unit directions (T, 3) in the robot root frame, per solved segment."""
        frame = self.human_frame(human)
        local = human.directions_in(frame)
        floor_normal = frame[:, 2, :]  # world z in the human frame (T, 3): the soles' target
        return {s: (floor_normal if s in SOLE_SEGMENTS else local[s]) @ self.reference.T for s in self.segments}

    def directions(self, angles: np.ndarray) -> dict[str, np.ndarray]:
        """Robot segment unit directions (T, 3) in the root frame for angles (T, J)."""
        pts, _, _ = self.kin.forward(np.atleast_2d(angles))
        return {s: unit(pts[:, b] - pts[:, a]) for s, (a, b) in self._seg_points.items()}

    # --- solving -----------------------------------------------------------------------------
    def solve(self, human: HumanMotion) -> np.ndarray:
        """Joint angles (T, J) in rad at the human's frames, within the joint limits."""
        # The banded solves are small: threaded BLAS only adds contention (100x slower on 2 cores).
        with threadpool_limits(limits=1, user_api="blas"):
            return self._solve(human)

    def _solve(self, human: HumanMotion) -> np.ndarray:
        targets = self.targets(human)
        frames = human.frames
        opts = self.options
        stand = np.clip(self.robot.stand_pose, self.robot.lower, self.robot.upper)
        angles = np.repeat(stand[None], frames, axis=0)
        if opts.restarts > 0:
            idx = _subsample(frames, max(1, int(opts.restart_step)))
            start = self._best_start(stand, {s: v[idx] for s, v in targets.items()})
            angles = _interpolate(idx, start, frames)
        k = max(1, int(opts.coarse_step))
        if k > 1 and frames >= 3 * k and opts.coarse_iterations > 0:
            idx = _subsample(frames, k)
            coarse = self._iterate(angles[idx], {s: v[idx] for s, v in targets.items()},
                                   opts.coarse_iterations, opts.lambda_vel / k, opts.lambda_acc / k**3)
            angles = _interpolate(idx, coarse, frames)
        angles = self._iterate(angles, targets, opts.iterations, opts.lambda_vel, opts.lambda_acc)
        if opts.blend_in_s > 0:
            angles = blend_from(stand, angles, int(round(opts.blend_in_s * FPS)))
        return angles

    def _best_start(self, stand: np.ndarray, targets: dict[str, np.ndarray]) -> np.ndarray:
        """Start poses (T, J): per frame and joint group, the best of several independent solves.

        Each start pose (the stand pose and ``restarts - 1`` random poses within the limits, the same
        for every frame) is solved frame by frame without smoothing; a Viterbi pass then picks one
        solution per frame and group, trading the fit against the joint change between frames
        (beyond ``switch_slack``), so the trajectory keeps to one solution branch unless another
        fits clearly better.
        """
        opts = self.options
        robot = self.robot
        frames = next(iter(targets.values())).shape[0]
        rng = np.random.default_rng(0)
        seeds = np.vstack([stand, rng.uniform(self.lower, self.upper, size=(opts.restarts - 1, robot.dof))])
        count = seeds.shape[0]
        tiled = {s: np.tile(v, (count, 1)) for s, v in targets.items()}
        solved = self._iterate(np.repeat(seeds, frames, axis=0), tiled, opts.restart_iterations, 0.0, 0.0)
        dirs = self.directions(solved)
        out = np.repeat(stand[None], frames, axis=0)
        for group in self.groups:
            cols = list(group.joints)
            cost = sum(self.weights[s] * np.sum((dirs[s] - tiled[s]) ** 2, axis=1) for s in group.segments)
            cost = cost + np.sum(self.choice_weights[cols] * (solved[:, cols] - stand[cols]) ** 2, axis=1)
            cand = solved[:, cols].reshape(count, frames, len(cols))
            choice = _viterbi(cost.reshape(count, frames), cand, opts.switch_cost, opts.switch_slack)
            out[:, cols] = cand[choice, np.arange(frames)]
        return out

    def _iterate(self, angles: np.ndarray, targets: dict[str, np.ndarray], iterations: int,
                 lambda_vel: float, lambda_acc: float) -> np.ndarray:
        opts = self.options
        lower, upper = self.lower, self.upper
        stand = np.clip(self.robot.stand_pose, lower, upper)
        angles = np.clip(angles, lower, upper)
        diagonals = temporal_diagonals(angles.shape[0], lambda_vel, lambda_acc)
        for _ in range(iterations):
            pts, origins, axes = self.kin.forward(angles)
            for group in self.groups:
                cols = list(group.joints)
                x = angles[:, cols]
                n = len(cols)
                jacs, errs = [], []
                for s in group.segments:
                    a, b = self._seg_points[s]
                    diff = pts[:, b] - pts[:, a]
                    length = np.maximum(np.linalg.norm(diff, axis=1), 1e-9)
                    d = diff / length[:, None]
                    jac = (self.kin.point_jacobians(pts, origins, axes, b, cols)
                           - self.kin.point_jacobians(pts, origins, axes, a, cols))
                    # derivative of the unit vector: (I - d d^T) / |diff|
                    jac = (jac - d[:, :, None] * (d[:, :, None] * jac).sum(axis=1)[:, None, :]) / length[:, None, None]
                    w = np.sqrt(self.weights[s])
                    jacs.append(w * jac)
                    errs.append(w * (d - targets[s]))
                jac = np.concatenate(jacs, axis=1)  # (T, 3 S, n)
                err = np.concatenate(errs, axis=1)  # (T, 3 S)
                jac_t = jac.transpose(0, 2, 1)
                hess = jac_t @ jac
                hess[:, range(n), range(n)] += self.posture[cols]
                grad = (jac_t @ err[:, :, None])[:, :, 0] + self.posture[cols] * (x - stand[cols])
                # pin joints at a limit that the gradient pushes outwards
                tgrad = grad + _temporal_gradient(x, diagonals)
                at_low = (x <= lower[cols] + 1e-9) & (tgrad > 0)
                at_high = (x >= upper[cols] - 1e-9) & (tgrad < 0)
                step = smoothed_step(hess, grad, x, lambda_vel, lambda_acc, opts.damping,
                                     fixed=at_low | at_high, diagonals=diagonals)
                biggest = np.abs(step).max(axis=1, keepdims=True)
                step *= np.minimum(1.0, opts.max_step / np.maximum(biggest, 1e-12))
                angles[:, cols] = np.clip(x + step, lower[cols], upper[cols])
        return angles

    # --- results -----------------------------------------------------------------------------
    def trajectory(self, human: HumanMotion) -> Trajectory:
        """:meth:`solve` as a :class:`Trajectory` at 100 fps with provenance metadata."""
        angles = self.solve(human)
        meta = {
            "robot": self.robot.name,
            "kind": "retargeted human dance (Direct baseline, no balance)",
            "source": human.source,
            "audio_path": str(human.audio_path) if human.audio_path else None,
            "start_s": human.start_s,
            "fps": FPS,
            "human": human.metadata,
            "segments": list(self.segments),
        }
        return Trajectory.from_fps(self.robot.joint_names, angles, fps=FPS, metadata=meta)


def _subsample(frames: int, step: int) -> np.ndarray:
    """Every ``step``-th frame index, always including the last frame."""
    idx = np.arange(0, frames, step)
    return idx if idx[-1] == frames - 1 else np.append(idx, frames - 1)


def _interpolate(idx: np.ndarray, values: np.ndarray, frames: int) -> np.ndarray:
    """Linear interpolation of ``values`` (len(idx), J) at frames ``idx`` to all ``frames``."""
    t = np.arange(frames)
    return np.stack([np.interp(t, idx, values[:, j]) for j in range(values.shape[1])], axis=1)


def _viterbi(cost: np.ndarray, candidates: np.ndarray, switch_cost: float, slack: float = 0.0) -> np.ndarray:
    """Cheapest path (T,) of candidate indices (K, T, n): unary ``cost`` (K, T) plus, between frames,
    ``switch_cost * max(0, |dx|^2 - slack^2)``: ordinary motion is free, jumps between branches are not."""
    count, frames = cost.shape
    total = cost[:, 0].copy()
    back = np.zeros((frames, count), dtype=np.int64)
    for t in range(1, frames):
        diff = candidates[:, t][:, None, :] - candidates[:, t - 1][None, :, :]  # (K now, K before, n)
        step = total[None, :] + switch_cost * np.maximum(np.sum(diff * diff, axis=2) - slack * slack, 0.0)
        back[t] = np.argmin(step, axis=1)
        total = step[np.arange(count), back[t]] + cost[:, t]
    path = np.empty(frames, dtype=np.int64)
    path[-1] = int(np.argmin(total))
    for t in range(frames - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


def _temporal_gradient(x: np.ndarray, diagonals: list[np.ndarray]) -> np.ndarray:
    """(lambda L) x for the banded temporal matrix given by its diagonals (per variable)."""
    out = diagonals[0][:, None] * x
    for k in (1, 2):
        c = diagonals[k]
        if c.size:
            out[:-k] += c[:, None] * x[k:]
            out[k:] += c[:, None] * x[:-k]
    return out


def _group(segments: tuple[str, ...], moving: dict[str, set[int]]) -> tuple[JointGroup, ...]:
    """Connected components of segments that share joints."""
    parent: dict[int, int] = {}

    def find(i: int) -> int:
        while parent.setdefault(i, i) != i:
            i = parent[i]
        return i

    for s in segments:
        js = sorted(moving[s])
        for j in js[1:]:
            parent[find(j)] = find(js[0])
        find(js[0])
    comps: dict[int, list[int]] = {}
    for j in parent:
        comps.setdefault(find(j), []).append(j)
    groups = []
    for joints in comps.values():
        js = tuple(sorted(joints))
        segs = tuple(s for s in segments if moving[s] & set(js))
        groups.append(JointGroup(js, segs))
    return tuple(sorted(groups, key=lambda g: g.joints))


def blend_from(start: np.ndarray, angles: np.ndarray, frames: int) -> np.ndarray:
    """Blend from ``start`` (J,) into ``angles`` (T, J) over the first ``frames`` (smoothstep)."""
    frames = min(frames, angles.shape[0])
    if frames <= 1:
        return angles
    s = np.linspace(0.0, 1.0, frames)
    w = (s * s * (3 - 2 * s))[:, None]
    out = angles.copy()
    out[:frames] = start * (1 - w) + angles[:frames] * w
    return out


def dance_limits(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """The limits (J,), (J,) rad the retargeter keeps to: the robot's, except on a joint whose limits
    span a full turn or more. Such a joint has no real limit (MuJoCo Menagerie's OP3: +-pi on every
    joint), and there a solve can turn a limb over into a branch that points its segments the same
    way: OP3's left leg danced with its hip yaw at -pi and both ankles near pi (its limb errors
    larger than from the stand pose alone, its MSE floor 0.14 rad^2). Those joints keep within
    :data:`FULL_TURN_REACH` of the stand pose (the legs' entry), the most a dancer's joint turns."""
    lower, upper = robot.lower.astype(np.float64), robot.upper.astype(np.float64)
    stand = np.clip(robot.stand_pose, lower, upper)
    full = spans_full_turn(lower, upper)
    legs = {n for chain in ("left_leg", "right_leg") for n in robot.chains.get(chain, ())}
    reach = np.array([FULL_TURN_REACH["legs" if n in legs else "rest"] for n in robot.joint_names])
    return (np.where(full, np.maximum(lower, stand - reach), lower),
            np.where(full, np.minimum(upper, stand + reach), upper))


def retarget(human: HumanMotion, robot: Robot, options: RetargetOptions | None = None) -> Trajectory:
    """Retarget ``human`` onto ``robot``: joint angles at 100 fps (one row per human frame)."""
    return Retargeter(robot, options).trajectory(human)

