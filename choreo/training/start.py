"""Where the two phases start: the base pose G's amplitude gate closes onto (before pre-training) and
the gate's first values (when the adversarial phase begins), each the largest MuJoCo keeps standing
(docs/training.md, *The training loop*). Angles are rad, (T, J) float64 at 100 frames/s.

A robot whose arms alone topple it when they dance the human's full amplitude (Unitree G1: heavy,
fast arms and a turning waist) gets the stages after G as G's dances will have them (the planted
feet, the balance filter) and, with ``reaction_limit``, the reaction limit
(:mod:`choreo.body.reaction`: the upper body held back at the moments the feet cannot hold), and a
*body share*: the share of the dancer's motion outside the legs, found by bisection, at which
MuJoCo keeps it standing that way (1 where the reaction limit alone keeps it up). The gate then
starts at that share, and :class:`BaseChoice` says what fell above it (measured: which dance, when, why).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from choreo.body.stages import build_stages
from choreo.body.support import flatten_feet, leg_mask, support_projector
from choreo.model.generator import Generator
from choreo.motion.simulation import SimulationResult, Simulator
from choreo.motion.trajectory import Trajectory
from choreo.robot.model import Robot
from choreo.training.config import TrainConfig
from choreo.training.data import TrainingDance

START_BODY_GATES = (0.95, 0.85, 0.75)
"""Gate values for the joints outside the legs tried when adversarial training starts (0.95: as in
pre-training), as shares of the body share the base pose stood with (1 for NAO and OP2)."""

MIN_BODY_SHARE = 1.0 / 32
"""The smallest share of the dancer's motion outside the legs the searches try; below it the
robot is taken to be too weak for the music."""


@dataclass(frozen=True)
class BaseChoice:
    """What :func:`choose_base_pose` found: the base pose (J,) rad at ``fraction`` of the way from the
    stand to the median human posture; the share of the dancer's motion outside the legs
    (``body_share``) and of the projected leg motion (``leg_margin``) that stood on it; whether
    the stages need the reaction limit (``limit_reaction``); and, when the body share is below 1,
    ``note``: what fell above it (dance, time, reason), else ''."""

    fraction: float
    base: np.ndarray
    body_share: float
    leg_margin: float
    note: str = ""
    limit_reaction: bool = False
    held: str = ""  # with the reaction limit: how much it held back (BaseTest.held_back)


def legs_as_g_moves(G: Generator, base: np.ndarray, support: np.ndarray, deviation: np.ndarray,
                    fade: bool = True) -> np.ndarray:
    """Angles (T, J) float64 for a deviation (T, J) from ``base`` treated as G treats its own
    (:meth:`Generator.place`: faded in from the song's start unless ``fade`` is False, low-passed,
    mapped by ``support``, fitted, clipped)."""
    device = G.smoothed.device

    def tensor(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.asarray(a, dtype=np.float64)).to(device)

    with torch.no_grad():
        return G.place(tensor(deviation)[None], base=tensor(base), support=tensor(support), fade=fade)[0].cpu().numpy()


def first_fall(results: list[SimulationResult], names: list[str], total: int | None = None) -> str:
    """The earliest fall of ``results`` (one a dance of ``names``, of ``total`` dances tested) in
    words, '' if none fell; "at least" where some were not played to their end (a batch stopped at
    that fall, :meth:`Simulator.play_many`'s ``stop_batch_at_fall``, or not played at all)."""
    fell = [(r.fall_time_s, n, r.fall_reason) for r, n in zip(results, names) if r.fell]
    if not fell:
        return ""
    t, name, why = min(fell, key=lambda f: f[0])
    total = len(results) if total is None else total
    cut = len(results) < total or any(not r.fell and r.simulated_s + 1e-9 < r.duration_s for r in results)
    return f"{'at least ' if cut else ''}{len(fell)} of {total} dances fall, {name} first at {t:.1f} s ({why})"


class BaseTest:
    """Plays every training dance from one base pose: the legs at the base plus a share of the
    projected human leg motion (as G moves its own; faded in at the song's start as G's are unless
    ``fade`` is False, the stricter test), the rest of the body at the base plus a share of the
    human motion; ``stages`` also puts them through the stages after G (with the reaction limit if
    ``limit``)."""

    def __init__(self, robot: Robot, dances: list[TrainingDance], config: TrainConfig, G: Generator,
                 simulator: Simulator, base: np.ndarray, stages: bool, limit: bool = False,
                 fade: bool = True) -> None:
        self.robot, self.dances, self.G, self.simulator = robot, dances, G, simulator
        self.base, self.legs, self.fade = base, leg_mask(robot), fade
        self.support = support_projector(robot, base) if config.double_support else np.eye(robot.dof)
        self.stages = build_stages(robot, config.stage_config(limit), base, guards=False) if stages else None
        self.last = ""  # the last test's first fall in words ('' if everything stood)
        self._hardest = 0  # the dance that fell first in the last test that fell
        self.held = np.zeros(3)  # with the reaction limit: frames, sum of the factor, frames over (tip, twist)
        self.over = np.zeros(2)

    def dance(self, human: np.ndarray, body: float, legs: float) -> np.ndarray:
        """One dance (T, J) rad for the human dance ``human`` (T, J) at the shares ``body`` and ``legs``
        (the rest of the body faded in as G fades it, :attr:`GeneratorConfig.fade_body`)."""
        deviation = human - self.base
        if self.G.config.fade_body and self.G.config.fade_in > 0:
            fade = self.G.fade_factors(0, len(human), torch.float64)[0].cpu().numpy()
            rest = np.clip(self.base + fade * body * deviation, self.robot.lower, self.robot.upper)
        else:
            rest = human if body == 1.0 else np.clip(self.base + body * deviation, self.robot.lower, self.robot.upper)
        angles = np.where(self.legs, legs_as_g_moves(self.G, self.base, self.support, legs * deviation, self.fade),
                          rest)
        if self.stages is None:
            return angles
        out = self.stages.apply(angles)
        if getattr(self.stages, "limit", None) is not None:
            self.held += (len(out), float(self.stages.last_share.sum()), 0.0)
            self.over += self.stages.last_over
        return out

    def held_back(self) -> str:
        """What the reaction limit did on the last test, in words ('' without it)."""
        frames, kept, _ = self.held
        if frames == 0:
            return ""
        tip, twist = 100 * self.over / frames
        return (f"it kept {100 * kept / frames:.0f} % of the motion outside the legs on average; before it, "
                f"{tip:.1f} % of the frames asked for more tip and {twist:.1f} % for more twist than the feet hold")

    def stands(self, body: float, legs: float) -> bool:
        """Whether MuJoCo keeps the robot standing through every training dance at these shares.

        The dance that fell first in the last test is made and played first, alone: where it falls
        again, no other dance is made (the stages are most of a test's time) or played, and
        :meth:`held_back` covers that dance alone."""
        self.held[:], self.over[:] = 0.0, 0.0

        def made(i: int) -> Trajectory:
            return Trajectory.from_fps(self.robot.joint_names, self.dance(self.dances[i].angles, body, legs))

        results = {self._hardest: self.simulator.play(made(self._hardest))}
        rest = [i for i in range(len(self.dances)) if i != self._hardest]
        if rest and not results[self._hardest].fell:
            results.update(zip(rest, self.simulator.play_many([made(i) for i in rest], stop_batch_at_fall=True)))
        order = sorted(results)
        self.last = first_fall([results[i] for i in order], [self.dances[i].name for i in order], len(self.dances))
        fell = [i for i in order if results[i].fell]
        if fell:
            self._hardest = min(fell, key=lambda i: results[i].fall_time_s)
        return not self.last


def base_at(robot: Robot, median: np.ndarray, s: float, config: TrainConfig) -> np.ndarray:
    """``stand + s (median - stand)`` (J,) rad in the limits, its soles made coplanar with ``double_support``."""
    stand = robot.stand_pose.astype(np.float64)
    base = np.clip(stand + s * (median - stand), robot.lower, robot.upper)
    return flatten_feet(robot, base) if config.double_support else base


def choose_base_pose(robot: Robot, dances: list[TrainingDance], config: TrainConfig, G: Generator,
                     simulator: Simulator) -> BaseChoice:
    """The pose G's amplitude gate closes onto: ``stand + s (median human pose - stand)``, with
    its soles made coplanar (:func:`choreo.body.support.flatten_feet`) when ``double_support``.

    ``s`` is the largest of ``base_fractions`` for which MuJoCo keeps the robot standing through
    every training dance with its legs at that pose plus ``base_margin`` of the human leg
    motion (through the support map when ``double_support``, low-passed and fitted as G's is;
    the rest of the body dancing p^H), first not faded in (stricter than G's dances: on NAO a base
    that passed only faded in, ``s = 1``, let G's own dances fall where ``s = 0.75``'s stood), then,
    if no base passes that, faded in as G's are (a start from rest with the legs' full motion alone
    fails OP3 on every base: DANCE_C_4 falls 0.3 s in; faded in it stands at ``s = 1``).
    A base nearer the human posture lowers the MSE floor; a margin leaves the gate room to open
    (docs/training.md, *The training loop*). If none stands, :func:`search_body_share` lowers the
    motion instead.
    """
    median = np.median(np.concatenate([d.angles for d in dances], axis=0), axis=0)
    margin = config.base_margin
    fell = ""
    for fade, s in itertools.product((False, True), sorted(config.base_fractions, reverse=True)):
        base = base_at(robot, median, s, config)
        test = BaseTest(robot, dances, config, G, simulator, base, stages=False, fade=fade)
        if margin <= 0:  # no leg motion: no map needed
            test.support = np.eye(robot.dof)
        if test.stands(1.0, margin):
            return BaseChoice(float(s), base, 1.0, margin)
        fell = test.last if fade and not fell else fell
    if not config.body_share_search:
        return BaseChoice(0.0, robot.stand_pose.astype(np.float64).copy(), 1.0, margin)
    choice = search_body_share(robot, dances, config, G, simulator, median)
    if not choice.limit_reaction:
        return choice
    note = (f"the dancer's full motion falls on every base ({fell}): the stages hold the upper body back "
            f"where the feet cannot hold it (the reaction limit; {choice.held})")
    return dataclasses.replace(choice, note=note + (f"; {choice.note}" if choice.note else ""))


def search_body_share(robot: Robot, dances: list[TrainingDance], config: TrainConfig, G: Generator,
                      simulator: Simulator, median: np.ndarray) -> BaseChoice:
    """The base pose and the largest share k of the motion that stands on it, for a robot that falls
    with the full body motion on every base: k (the body share; the leg margin ``k * base_margin``)
    is bisected ``body_share_steps`` times in (0, 1] on the stand's base (``s = 0``), the dances
    put through the stages after G as G's will be (with the reaction limit if ``reaction_limit``);
    then the largest of ``base_fractions`` that stands at that k is the base. k is
    ``MIN_BODY_SHARE`` (and the note says so) if even that falls."""
    margin, limit = config.base_margin, config.reaction_limit
    stand_base = base_at(robot, median, 0.0, config)
    test = BaseTest(robot, dances, config, G, simulator, stand_base, stages=True, limit=limit)
    low, high, fell_at = 0.0, 1.0, (1.0, "")
    if test.stands(1.0, margin):  # the stages alone keep it standing
        low = 1.0
    for _ in range(config.body_share_steps if low < 1.0 else 0):
        middle = 0.5 * (low + high)
        if test.stands(middle, margin * middle):
            low = middle
        else:
            high, fell_at = middle, (middle, test.last)
    if low == 0.0:
        low = MIN_BODY_SHARE
        if not test.stands(low, margin * low):
            note = (f"too weak for the music: with {100 * low:.0f} % of the dancer's motion it still falls: "
                    f"{test.last}")
            return BaseChoice(0.0, stand_base, low, margin * low, note, limit, test.held_back())
    note = "" if low == 1.0 else (
        f"too weak for the dancer's full motion: stands with {100 * low:.0f} % of it outside the legs "
        f"(legs {100 * margin * low:.0f} %); at {100 * fell_at[0]:.0f} % {fell_at[1]}")
    for s in sorted((f for f in config.base_fractions if f > 0), reverse=True):
        base = base_at(robot, median, s, config)
        at = BaseTest(robot, dances, config, G, simulator, base, stages=True, limit=limit)
        if at.stands(low, margin * low):
            return BaseChoice(float(s), base, low, margin * low, note, limit, at.held_back())
    test.stands(low, margin * low)  # for what the reaction limit did there
    return BaseChoice(0.0, stand_base, low, margin * low, note, limit, test.held_back())


def set_gate(G: Generator, legs: np.ndarray, body: float, leg_share: float) -> None:
    """Set G's gate biases to the shares ``body`` (arms, head) and ``leg_share`` (``legs``, (J,)
    bool), both in (0, 1)."""
    mask = torch.from_numpy(legs).to(G.gate_head.bias.device)
    with torch.no_grad():
        G.gate_head.bias[~mask] = math.log(body / (1.0 - body))
        G.gate_head.bias[mask] = math.log(leg_share / (1.0 - leg_share))


def find_gate_start(G: Generator, legs: np.ndarray, config: TrainConfig, stands: Callable[[float, float], bool],
                    body_share: float = 1.0, leg_margin: float | None = None) -> tuple[float, float] | None:
    """The gate's start ``(leg share, body)``, G's gate left set to it; None without a gate to start
    (no gate, no legs, or ``base_margin`` outside (0, 1)). ``stands(body, legs)`` sets the gate and
    says whether MuJoCo keeps the robot standing through every dance as G then generates it.

    With the leg margin m (the share of the projected human leg motion that
    :func:`choose_base_pose` saw standing, ``base_margin`` by default) and its body share b (1
    unless the full motion fell), the start is the first pair (body, legs) of
    ``b *`` :data:`START_BODY_GATES` x ``(m, 3m/4, m/2, m/4)`` that stands: the adversarial phase
    then starts on the stable side of the fall boundary, its first epoch is stable, and the MSE
    term opens the gate from there at the slower post-stable rate. If none stands, both shares of
    the last pair are halved until one does (down to :data:`MIN_BODY_SHARE` of the body; the last
    pair tried is kept if none does) and the body's share is then bisected ``gate_start_refine_steps``
    times between the halved share that stood and the one that fell. With ``gate_start_refine_steps`` n > 0 the leg share is then
    bisected n times between that share and 1 at the same body gate, and the gate starts at the
    largest share that stood.
    """
    margin = config.base_margin
    if G.gate_head is None or not 0.0 < margin < 1.0 or not legs.any():
        return None
    m = margin if leg_margin is None else leg_margin
    shares = (m, 0.75 * m, 0.5 * m, 0.25 * m)
    for body, share in itertools.product([body_share * g for g in START_BODY_GATES], shares):
        if stood := stands(body, share):
            break
    fell_body = None
    while not stood and config.body_share_search and body / 2 >= MIN_BODY_SHARE * START_BODY_GATES[-1]:
        fell_body, body, share = body, body / 2, share / 2
        stood = stands(body, share)
    if stood and fell_body is not None:  # bisect the body's share up toward the one that fell
        low, high = body, fell_body
        for _ in range(config.gate_start_refine_steps):
            middle = 0.5 * (low + high)
            low, high = (middle, high) if stands(middle, share) else (low, middle)
        body = low
    if stood:  # bisect upward toward a fully open leg gate
        low, high = share, 1.0
        for _ in range(config.gate_start_refine_steps):
            middle = 0.5 * (low + high)
            low, high = (middle, high) if stands(body, middle) else (low, middle)
        share = low
        set_gate(G, legs, body, share)
    return share, body
