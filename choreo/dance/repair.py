"""Repairing a dance that falls in simulation, keeping it as close as possible to the generator's.

A song the model was not trained on may make the robot fall. :func:`repair` finds the fall
time t_f, pulls the legs (then, if needed, the whole body) towards the stand pose in a smooth
window before t_f, and plays the result again, until the dance completes or the rounds run out.
Each round touches only the part of the dance where the robot fell, so the rest stays as G made it;
the frames before a change stay bit for bit as they were (:func:`changed`), so a candidate plays as
its base did until the change.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from choreo.motion.simulation import SimulationResult
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot

LOWER_BODY_CHAINS = ("left_leg", "right_leg", "spine")
UPPER_BODY_CHAINS = ("left_arm", "right_arm", "head")
GLOBAL_ROUNDS = 4
"""Verifications kept for the global stage (:func:`_least_amount`: the least attenuation, the full one
and two bisections)."""
STEP_ROUNDS = 3
"""Verifications the global stage may add to its least attenuation while each falls later (:func:`_step_tails`)."""


@dataclass
class RepairResult:
    """The repaired dense dance, its final simulation, and what was done."""

    trajectory: Trajectory
    result: SimulationResult
    rounds: int
    repaired: bool
    history: list[dict] = field(default_factory=list)

    @property
    def completed(self) -> bool:
        return not self.result.fell


def _joint_mask(robot: Robot, chains: tuple[str, ...]) -> np.ndarray:
    names = {j for c in chains for j in robot.chains.get(c, ())}
    return np.array([n in names for n in robot.joint_names])


def window_weights(times: np.ndarray, start_s: float, end_s: float, fade_s: float) -> np.ndarray:
    """(T,) weights in [0, 1]: 1 on [start_s, end_s], raised-cosine fades of ``fade_s`` outside it."""
    w = np.zeros_like(times)
    inside = (times >= start_s) & (times <= end_s)
    w[inside] = 1.0
    before = (times >= start_s - fade_s) & (times < start_s)
    after = (times > end_s) & (times <= end_s + fade_s)
    w[before] = 0.5 - 0.5 * np.cos(np.pi * (times[before] - (start_s - fade_s)) / fade_s)
    w[after] = 0.5 + 0.5 * np.cos(np.pi * (times[after] - end_s) / fade_s)
    return w


def attenuate(robot: Robot, trajectory: Trajectory, weights: np.ndarray, joints: np.ndarray) -> Trajectory:
    """Pull ``joints`` (J,) bool towards the stand pose by ``weights`` (T,): 1 means fully at stand."""
    stand = robot.stand_pose[None, :]
    scale = 1.0 - weights[:, None] * joints[None, :]
    angles = stand + scale * (trajectory.angles - stand)
    return Trajectory(trajectory.joint_names, trajectory.times, angles, dict(trajectory.metadata))


SPLICE_S = 0.5
"""A candidate keeps its base's frames bit for bit up to this long (s) before its change begins."""
SPLICE_JUMP_RAD = 1e-6
"""...if ``make_safe`` moved the frame there by less than this (rad); else it is ``make_safe``'s as it is."""


Near = Callable[[Trajectory, Trajectory, int, int], "Trajectory | None"]
"""``near(base, changed, first, last)``: ``make_safe`` of ``changed``, which equals the safe ``base``
outside frames ``first``..``last``, redone near the change only, or None where it cannot
(:func:`choreo.motion.safety.resafe_near`)."""

Remake = Callable[[Trajectory, np.ndarray, np.ndarray], Trajectory]
"""``remake(base, weights, joints)``: the candidate :func:`changed` makes of ``base``."""


def changed(robot: Robot, base: Trajectory, weights: np.ndarray, joints: np.ndarray,
            make_safe: Callable[[Trajectory], Trajectory], near: Near | None = None) -> Trajectory:
    """``make_safe`` of ``base`` attenuated by ``weights`` (T,) on ``joints`` (J,) bool
    (:func:`attenuate`), with ``base``'s own frames before the change (:data:`SPLICE_S`). ``make_safe``'s
    filters run both ways, so a change late in a dance moves frames long before it by up to microradians;
    a simulation of a dance near the edge of a fall diverges from the last one's from there, and may fall
    before the change. With the frames before it as they were, a candidate plays as its base did until
    its change begins. With ``near``, only the stretch around the change is made safe again where that
    settles: every frame outside it stays ``base``'s."""
    candidate = attenuate(robot, base, weights, joints)
    touched = np.flatnonzero(weights > 0)
    if near is not None and touched.size:
        quick = near(base, candidate, int(touched[0]), int(touched[-1]))
        if quick is not None:
            return quick
    safe = make_safe(candidate)
    if touched.size == 0 or not np.array_equal(safe.times, base.times):
        return safe
    keep = int(np.searchsorted(base.times, base.times[touched[0]] - SPLICE_S))
    if keep == 0 or np.abs(safe.angles[keep] - base.angles[keep]).max() >= SPLICE_JUMP_RAD:
        return safe
    angles = safe.angles.copy()
    angles[:keep] = base.angles[:keep]
    return Trajectory(safe.joint_names, safe.times, angles, dict(safe.metadata))


class _Attempts:
    """The verifications of one repair: counts them and records each in ``history``."""

    def __init__(self, verify: Callable[[Trajectory], SimulationResult], history: list[dict]) -> None:
        self._verify = verify
        self.history = history
        self.rounds = 0

    def __call__(self, candidate: Trajectory, note: dict) -> SimulationResult:
        """Verify ``candidate`` and record it as the next round, with ``note`` (what was changed)."""
        self.rounds += 1
        out = self._verify(candidate)
        self.history.append({"round": self.rounds, **note, "fall_time_s": out.fall_time_s})
        return out


@dataclass
class _Progress:
    """Where a repair stands: the dance it has now, that dance's verdict, and the earliest fall (s)."""

    current: Trajectory
    result: SimulationResult
    first_fall_s: float


def repair(
    robot: Robot,
    trajectory: Trajectory,
    verify: Callable[[Trajectory], SimulationResult],
    make_safe: Callable[[Trajectory], Trajectory] = lambda t: t,
    near: Near | None = None,
    max_rounds: int = 15,
    local_rounds: int = 8,
    lead_s: float = 1.5,
    fade_s: float = 0.5,
) -> RepairResult:
    """Repair ``trajectory`` (dense, in ``robot.joint_names`` order) until ``verify`` says it completes.

    ``verify`` plays the dance as it will be exported (after key fitting and quantisation);
    ``make_safe`` re-applies the safety limits after each change (``near``, if given, near the change
    only, where it can: :func:`changed`), and may change the dance's length
    (its ramps lengthen it, resampling may shorten it): each attenuation is weighted on the times of
    the dance it changes. First up to ``local_rounds`` local fixes (legs towards the stand pose just
    before each fall, two strengths a spot; a dance on a servo ensemble falls at one spot after
    another); if the robot still falls, or falls again at a spot whose legs are already at the
    stand pose, the least attenuation of the tail that completes: the legs from the spot it falls
    at then, stepped (:func:`_step_tails`) and bisected (:func:`_least_amount`); if that falls, from
    the first trouble spot, the legs, then the whole body (``GLOBAL_ROUNDS`` + ``STEP_ROUNDS``
    verifications are kept for it). At most ``max_rounds`` verifications in all.
    """
    legs = _joint_mask(robot, LOWER_BODY_CHAINS)
    if not legs.any():
        legs = np.ones(robot.dof, dtype=bool)
    result = verify(trajectory)
    history: list[dict] = [{"round": 0, "fall_time_s": result.fall_time_s}]
    if not result.fell:
        return RepairResult(trajectory, result, 0, False, history)
    attempt = _Attempts(verify, history)
    state = _Progress(trajectory, result, float(result.fall_time_s))
    local = min(local_rounds, max(max_rounds - GLOBAL_ROUNDS - STEP_ROUNDS, min(4, max_rounds)))
    remake: Remake = partial(changed, robot, make_safe=make_safe, near=near)
    _repair_locally(state, attempt, legs, remake, local, lead_s, fade_s)
    if state.result.fell:
        _repair_globally(robot, state, attempt, legs, remake, max_rounds, lead_s, fade_s)
    return RepairResult(state.current, state.result, attempt.rounds, True, history)


def _repair_locally(state: _Progress, attempt: _Attempts, legs: np.ndarray, remake: Remake, max_rounds: int,
                    lead_s: float, fade_s: float) -> None:
    """Pull the ``legs`` (J,) bool towards the stand pose in a window before each fall, stronger each
    time the robot falls again within the same 2 s, while ``attempt`` has made fewer than ``max_rounds``
    and no spot has fallen with its legs fully pulled (local fixes cannot help there)."""
    strength: dict[int, float] = {}
    while state.result.fell and attempt.rounds < max_rounds:
        t_f = float(state.result.fall_time_s)
        state.first_fall_s = min(state.first_fall_s, t_f)
        key = int(t_f // 2.0)  # falls within the same 2 s are the same trouble spot
        if strength.get(key, 0.0) >= 1.0:
            return
        amount = min(1.0, strength.get(key, 0.0) + 0.5)
        strength[key] = amount
        start = max(0.0, t_f - lead_s * (1.0 + amount))
        weights = amount * window_weights(state.current.times, start, t_f + 0.25, fade_s)
        candidate = remake(state.current, weights, legs)
        state.result = attempt(candidate, {"stage": "local", "window_s": [round(start, 3), round(t_f + 0.25, 3)],
                                           "amount": amount})
        state.current = candidate


def _step_tails(state: _Progress, attempt: _Attempts, legs: np.ndarray, remake: Remake, max_rounds: int,
                lead_s: float, fade_s: float) -> bool:
    """Pull the ``legs`` (J,) bool by :data:`LEAST_AMOUNT` more from ``4 lead_s`` before the fall to
    the dance's end, keeping each candidate that stands or falls ``lead_s`` later than the one
    before, until one does not or ``attempt`` has made ``max_rounds``: a dance that falls spot after
    spot gets a tail that strengthens where it needs to, not one attenuation from its first trouble
    on. True if the last candidate was not kept (the least attenuation from the fall it left has
    been tried)."""
    while state.result.fell and attempt.rounds < max_rounds:
        t_f = float(state.result.fall_time_s)
        start = max(0.0, t_f - 4.0 * lead_s)
        candidate = remake(state.current, LEAST_AMOUNT * _tail_weights(state.current, start, fade_s), legs)
        result = attempt(candidate, {"stage": "global", "joints": "legs", "from_s": round(start, 3),
                                     "amount": LEAST_AMOUNT})
        if result.fell and float(result.fall_time_s) < t_f + lead_s:
            return True
        state.current, state.result = candidate, result
    return False


def _tail_weights(trajectory: Trajectory, start_s: float, fade_s: float) -> np.ndarray:
    """(T,) weights on ``trajectory``'s own times: 1 from ``start_s`` to its end, faded in over ``fade_s``."""
    return window_weights(trajectory.times, start_s, float(trajectory.times[-1]) + fade_s, fade_s)


def _repair_globally(robot: Robot, state: _Progress, attempt: _Attempts, legs: np.ndarray, remake: Remake,
                     max_rounds: int, lead_s: float, fade_s: float) -> None:
    """The smallest attenuation of the dance's tail that completes. First the legs from ``4 lead_s``
    before the spot the dance falls at now: the spots before it stand (the local fixes made them, or
    they always did) and stay as they are; the least attenuation first, stepped up from each later
    fall while it gets further (:func:`_step_tails`), then bisected. If that falls (the legs' turn to
    the stand pose comes too late), from the first trouble spot on: the legs, and if the legs at the
    stand pose still fall, they stay there and the whole body is attenuated."""
    late = max(0.0, float(state.result.fall_time_s) - 4.0 * lead_s)  # 2 lead_s was too late on NAO's R_3
    early = max(0.0, state.first_fall_s - 2.0 * lead_s)
    if late > early and attempt.rounds < max_rounds:
        least_tried = False
        if max_rounds - attempt.rounds >= 2:  # room for the full attenuation after it
            limit = max(attempt.rounds + 1, min(attempt.rounds + 1 + STEP_ROUNDS, max_rounds - GLOBAL_ROUNDS + 1))
            least_tried = _step_tails(state, attempt, legs, remake, limit, lead_s, fade_s)
            if not state.result.fell:
                return
            late = max(0.0, float(state.result.fall_time_s) - 4.0 * lead_s)
        weights = _tail_weights(state.current, late, fade_s)
        found = _least_amount(state.current, weights, legs, "legs", attempt, remake, max_rounds, late, least_tried)
        if not found[1].fell:
            state.current, state.result = found
            return
    base = state.current
    for joints, label in ((legs, "legs"), (np.ones(robot.dof, dtype=bool), "whole_body")):
        if attempt.rounds >= max_rounds:
            return
        weights = _tail_weights(base, early, fade_s)  # on the dance attenuated now: make_safe changes lengths
        state.current, state.result = found = _least_amount(base, weights, joints, label, attempt, remake,
                                                            max_rounds, early)
        if not found[1].fell:
            return
        if label == "legs":
            base = found[0]  # the legs at the stand pose: keep them still and go on with the arms


LEAST_AMOUNT = 0.125
"""The weakest attenuation the global stage tries, first: the bisection's resolution (1/8)."""


def _least_amount(base: Trajectory, weights: np.ndarray, joints: np.ndarray, label: str, attempt: _Attempts,
                  remake: Remake, max_rounds: int, start_s: float,
                  least_tried: bool = False) -> tuple[Trajectory, SimulationResult]:
    """The least fraction of ``weights`` (T,) on ``base`` (T frames) whose attenuation completes, and
    its verdict: first :data:`LEAST_AMOUNT` unless ``least_tried`` (when it stands, nothing else is
    tried: a verification that falls stops at the fall, one that stands plays every model to the end), then the full
    attenuation, then a bisection between the two to within 0.13. Where nothing completes: the full
    attenuation (the last tried if the rounds ran out first) and its fall."""

    def trial(amount: float) -> tuple[Trajectory, SimulationResult]:
        candidate = remake(base, amount * weights, joints)
        return candidate, attempt(candidate, {"stage": "global", "joints": label, "from_s": round(start_s, 3),
                                              "amount": round(amount, 3)})

    lo = LEAST_AMOUNT if least_tried else 0.0
    if not least_tried and max_rounds - attempt.rounds >= 2:  # room for the full attenuation after it
        least = trial(LEAST_AMOUNT)
        if not least[1].fell:
            return least
        lo = LEAST_AMOUNT
    best = trial(1.0)
    if best[1].fell:
        return best
    hi = 1.0
    while attempt.rounds < max_rounds and hi - lo > 0.13:
        mid = 0.5 * (lo + hi)
        candidate = trial(mid)
        if candidate[1].fell:
            lo = mid
        else:
            hi, best = mid, candidate
    return best
