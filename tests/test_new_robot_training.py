"""A new robot's training with the defaults' start search (issue 23, point 3): a robot whose arms alone
topple it when they dance the human's full amplitude gets a body share at which MuJoCo keeps it
standing, the adversarial phase starts there (its first epoch stable), and the summary says what fell
above it; the time limit stops a training between epochs, resumably. Real MuJoCo, real torch, a tiny
biped with heavy arms written to a temporary folder (tests/data/tiny_biped's body)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from conftest import DATA

from choreo.body.support import leg_mask
from choreo.model.checkpoint import load_model
from choreo.model.generate import dance_angles
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import Trajectory
from choreo.robot import Robot
from choreo.training import start
from choreo.training.config import TrainConfig
from choreo.training.data import TrainingDance
from choreo.training.metrics import motion_parts
from choreo.training.networks import build_generator
from choreo.training.trainer import Trainer

ARMS = """
      <body name="l_arm" pos="0 0.1 0.05">
        <joint name="l_shoulder" type="hinge" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.12" size="0.012" mass="0.05"/>
        <body name="l_hand" pos="0 0 -0.12"><geom type="sphere" size="0.025" mass="{mass}"/></body>
      </body>
      <body name="r_arm" pos="0 -0.1 0.05">
        <joint name="r_shoulder" type="hinge" axis="0 1 0" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.12" size="0.012" mass="0.05"/>
        <body name="r_hand" pos="0 0 -0.12"><geom type="sphere" size="0.025" mass="{mass}"/></body>
      </body>"""

ARM_JOINTS = """
[[joints]]
name = "{name}"
lower = -2.0
upper = 2.0
velocity = 12.0
effort = 6.0
"""


def _biped_with_arms(folder, hand_kg: float) -> Robot:
    """tests/data/tiny_biped with a shoulder and a ``hand_kg`` hand on each side, in ``folder``."""
    shutil.copytree(DATA / "tiny_biped", folder)
    xml = (folder / "tiny.xml").read_text()
    head_end = xml.index("</body>", xml.index('<body name="head"')) + len("</body>")
    (folder / "tiny.xml").write_text(xml[:head_end] + ARMS.format(mass=hand_kg) + xml[head_end:])
    toml = (folder / "robot.toml").read_text()
    joints, rest = toml[:toml.index("[actuation]")], toml[toml.index("[actuation]"):]
    arms = "".join(ARM_JOINTS.format(name=n) for n in ("l_shoulder", "r_shoulder"))
    rest = rest.replace("[chains]", '[chains]\nleft_arm = ["l_shoulder"]\nright_arm = ["r_shoulder"]')
    (folder / "robot.toml").write_text(joints + arms + "\n" + rest)
    return Robot.from_dir(folder)


def _swinging_dance(robot: Robot, seconds: float = 6.0, seed: int = 0) -> TrainingDance:
    """Both arms swinging forward and back together (1.6 rad at 1.5 Hz), the hips a little; random music."""
    t = np.arange(int(seconds * 100)) / 100.0
    angles = np.tile(robot.stand_pose, (len(t), 1))
    names = list(robot.joint_names)
    for arm in ("l_shoulder", "r_shoulder"):
        angles[:, names.index(arm)] = 1.6 * np.sin(2 * np.pi * 1.5 * t)
    for hip in ("l_hip", "r_hip"):
        angles[:, names.index(hip)] += 0.05 * np.sin(2 * np.pi * 0.5 * t)
    features = np.random.default_rng(seed).normal(size=(len(t), 18)).astype(np.float32)
    return TrainingDance.validated(f"swing{seed}", features, angles, robot.dof)


def _burst_dance(robot: Robot, seconds: float = 8.0) -> TrainingDance:
    """Both arms swinging 0.3 rad at 1.5 Hz, and 1.6 rad from 3 s to 4.5 s; random music."""
    t = np.arange(int(seconds * 100)) / 100.0
    angles = np.tile(robot.stand_pose, (len(t), 1))
    amplitude = np.where((t > 3.0) & (t < 4.5), 1.6, 0.3)
    for arm in ("l_shoulder", "r_shoulder"):
        angles[:, list(robot.joint_names).index(arm)] = amplitude * np.sin(2 * np.pi * 1.5 * t)
    features = np.random.default_rng(0).normal(size=(len(t), 18)).astype(np.float32)
    return TrainingDance.validated("burst", features, angles, robot.dof)


def _config(**kw) -> TrainConfig:
    base = dict(seed=1, pretrain_epochs=20, epochs=2, windows_per_epoch=4, window_s=2.0, ramp_s=0.5,
                d_steps=2, d_batch=4, buffer_size=32, threads=1, channels=8, d_hidden=8, base_fractions=(0.5,),
                body_share_steps=3, gate_start_refine_steps=1)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def heavy(tmp_path_factory) -> Robot:
    return _biped_with_arms(tmp_path_factory.mktemp("robots") / "heavy_arms", hand_kg=0.6)


def test_heavy_arms_alone_topple_the_robot_and_the_search_finds_a_share_that_stands(heavy):
    dance = _swinging_dance(heavy)
    cfg = _config(reaction_limit=False)
    G = build_generator(heavy, cfg, [dance], "cpu")
    with Simulator(heavy, nthread=1) as sim:
        legs_still = np.where(leg_mask(heavy), heavy.stand_pose, dance.angles)
        assert sim.play_angles(legs_still[None])[0].fell  # the arms alone topple it
        choice = start.choose_base_pose(heavy, [dance], cfg, G, sim)
        assert 0.0 < choice.body_share < 1.0
        assert choice.leg_margin == pytest.approx(cfg.base_margin * choice.body_share)
        assert "fall" in choice.note and "swing0" in choice.note  # what fell above it, measured
        test = start.BaseTest(heavy, [dance], cfg, G, sim, choice.base, stages=True)
        assert test.stands(choice.body_share, choice.leg_margin)
        assert not test.stands(1.0, cfg.base_margin)
        off = start.choose_base_pose(heavy, [dance], _config(body_share_search=False, reaction_limit=False), G, sim)
        assert off.body_share == 1.0 and off.fraction == 0.0  # the old rule: the stand pose, full motion


def test_a_base_test_tries_the_dance_that_fell_first_alone_and_answers_as_playing_all(heavy):
    """Two gentle dances and a swing that topples the robot: once the swing has fallen, the next
    test makes and plays it first and stops there; a share at which everything stands plays all."""
    gentle = [TrainingDance.validated(f"still{k}", _swinging_dance(heavy, seed=k).features,
                                      np.tile(heavy.stand_pose, (600, 1)), heavy.dof) for k in (1, 2)]
    dances = gentle + [_swinging_dance(heavy)]
    cfg = _config(reaction_limit=False)
    G = build_generator(heavy, cfg, dances, "cpu")
    with Simulator(heavy, nthread=1) as sim:
        test = start.BaseTest(heavy, dances, cfg, G, sim, heavy.stand_pose, stages=False)
        made = []
        dance = test.dance
        test.dance = lambda human, body, legs: (made.append(len(made)), dance(human, body, legs))[1]
        assert not test.stands(1.0, 0.0) and "swing0" in test.last and len(made) == 3
        assert not test.stands(1.0, 0.0) and len(made) == 4  # the swing alone, first: it falls again
        assert test.last.startswith("at least 1 of 3 dances fall, swing0 first")
        assert test.stands(0.0, 0.0) and len(made) == 7  # nothing moves: every dance made and played


def test_the_reaction_limit_holds_the_arms_back_only_where_the_feet_cannot_hold_them(heavy):
    dance = _burst_dance(heavy)
    cfg = _config()  # reaction_limit: the default
    G = build_generator(heavy, cfg, [dance], "cpu")
    with Simulator(heavy, nthread=1) as sim:
        choice = start.choose_base_pose(heavy, [dance], cfg, G, sim)
        assert choice.limit_reaction and choice.body_share == 1.0
        assert "reaction limit" in choice.note and "burst" in choice.note  # what fell without it
        assert "% of the motion outside the legs on average" in choice.note and "twist" in choice.note
        limited = start.BaseTest(heavy, [dance], cfg, G, sim, choice.base, stages=True, limit=True)
        plain = start.BaseTest(heavy, [dance], cfg, G, sim, choice.base, stages=True)
        assert limited.stands(1.0, cfg.base_margin)
        assert not plain.stands(1.0, cfg.base_margin) and "at 3." in plain.last  # falls in the burst
    share, t = limited.stages.last_share, np.arange(dance.frames) / 100.0
    calm = (t < 2.5) | (t > 5.0)
    assert share[calm].min() > 0.9  # the slow swing is left as it is
    assert share[(t > 3.0) & (t < 4.5)].min() < 0.5  # the burst is held back


def test_a_new_robot_whose_arms_topple_it_trains_to_stable_epochs(heavy, tmp_path):
    dances = [_swinging_dance(heavy, seed=k) for k in range(2)]
    trainer = Trainer(heavy, dances, tmp_path / "run", config=_config())
    summary = trainer.run()
    assert summary["limit_reaction"] and trainer.stabilizer.limit is not None
    assert summary["body_share"] == 1.0 and "reaction limit" in summary["start_note"]
    assert summary["body_gate_start"] <= summary["body_share"]
    assert trainer.config.pretrain_epochs == 20  # no time limit reached: not shortened
    first = trainer.progress.history[20]
    assert first["phase"] == "adversarial" and first["stable"]  # the start is on the stable side
    assert summary["dancehat_stable"] and summary["stable_epochs"] >= 1
    assert summary["verdict"].startswith("stable") and summary["stop_reason"] == ""
    kept = load_model(tmp_path / "run" / "model.pt", heavy)  # its dances' motion, as the summary says
    made = [dance_angles(kept.generator("dancehat"), d.features, kept.stages, heavy) for d in dances]
    parts = motion_parts(made, [d.angles for d in dances], leg_mask(heavy))
    best = next(h for h in trainer.progress.history if h["epoch"] == summary["dancehat_epoch"])
    assert summary["dancehat_motion_ratio"] == pytest.approx(parts["all"], abs=1e-4)
    assert best["motion_legs"] == pytest.approx(parts["legs"], abs=1e-4)
    assert best["motion_rest"] == pytest.approx(parts["rest"], abs=1e-4)
    assert 0.0 < best["upper_share"] <= 1.0
    assert (summary["motion_note"] == "") == (parts["all"] >= 0.6)


def test_the_time_limit_shortens_pretraining_stops_between_epochs_and_a_resume_continues(heavy, tmp_path):
    dances, folder = [_swinging_dance(heavy, seed=2)], tmp_path / "run"
    cfg = _config(pretrain_epochs=1000, epochs=1, time_limit_s=1000.0, pretrain_time_share=1e-9)
    first = Trainer(heavy, dances, folder, config=cfg).run()
    assert first["pretrain_epochs"] == 11  # no time left for pre-training: shortened after 10 epochs
    assert first["adversarial_epochs"] == 1 and first["stop_reason"] == ""
    stopped = Trainer(heavy, dances, folder, resume=True, epochs=3, time_limit_s=1e-9).run()
    assert stopped["stop_reason"].startswith("time limit") and stopped["adversarial_epochs"] == 1
    assert load_model(folder / "model.pt", heavy).summary["stop_reason"] == stopped["stop_reason"]
    again = Trainer(heavy, dances, folder, resume=True, epochs=3, time_limit_s=0.0).run()  # 0: no limit
    assert again["stop_reason"] == "" and again["adversarial_epochs"] == 3 and again["pretrain_epochs"] == 11


def test_an_epoch_is_stable_only_if_the_whole_dances_also_stand_on_the_margin_servos(heavy, tmp_path):
    dance = _swinging_dance(heavy, seed=5)
    trainer = Trainer(heavy, [dance], tmp_path / "run", config=_config(pretrain_epochs=1, epochs=0))
    assert trainer.config.margin_servos == 1
    _, stab_outs, dances = trainer.generate_for_training()
    batch = trainer._sample_windows(stab_outs, dances)
    trajs = batch.trajectories(heavy.joint_names)
    margin = trainer.margin.plays(trajs[:len(batch.full)])
    assert len(margin) == len(batch.full) and all(scene is not None for _, scene in margin)
    results = trainer.simulator.play_many(trajs)
    assert not any(r.fell for r in results[:len(batch.full)])  # the start stands on the nominal servos
    fallen = trainer.simulator.play_angles(np.where(leg_mask(heavy), heavy.stand_pose, dance.angles)[None])
    assert fallen[0].fell
    assert trainer._label(batch, results, []).stable
    assert not trainer._label(batch, results, fallen).stable  # one fall on a margin variant: not stable
    # a stable epoch becomes the kept model only if its dances stand on the best_margin_servos variants too
    toppling = Trajectory.from_fps(heavy.joint_names, np.where(leg_mask(heavy), heavy.stand_pose, dance.angles))
    rollouts = trainer._label(batch, results, [])
    assert trainer.margin.stands_for_best(trainer.simulator, trajs[:len(batch.full)])
    assert not trainer.margin.stands_for_best(trainer.simulator, [toppling])
    trainer._keep_best(rollouts, 0.1, [toppling])
    assert trainer.progress.best_key[0] == 0.5  # ranked below any stable epoch that passed
    with torch.no_grad():  # the next epoch's G (the margin's verdicts are kept by the G state)
        next(trainer.G.parameters()).add_(1e-6)
    trainer._keep_best(rollouts, 0.2, trajs[:len(batch.full)])
    assert trainer.progress.best_key == (0.0, -1.0, 0.2)  # the robust one wins, though its MSE is higher
    # ... and their copies with 1e-4 rad of angle noise on the nominal servos
    noisy = trainer.margin.noisy(trajs[:len(batch.full)])
    assert len(noisy) == trainer.config.best_noise_copies * len(batch.full) == 2 * len(batch.full)
    shift = np.abs(noisy[0].angles - trajs[0].angles)
    assert 0 < shift.max() < 1e-3 and np.all(noisy[0].angles <= heavy.upper) and np.all(noisy[0].angles >= heavy.lower)
    np.testing.assert_array_equal(trainer.margin.noisy(trajs[:1])[0].angles, noisy[0].angles)  # the same draws
    trainer.margin.best_count = 0
    assert not trainer.margin.stands_for_best(trainer.simulator, [toppling])  # the noisy copies alone judge it


def test_a_g_state_checked_for_the_kept_model_is_not_simulated_again(heavy, tmp_path, monkeypatch):
    """The kept model's margin check remembers its verdict by the digest of the G state that made
    the dances (a rollback returns G to a state checked before): the same state, no simulation; a
    changed state, a new check."""
    from choreo.model.checkpoint import state_digest

    dance = _swinging_dance(heavy, seed=5)
    trainer = Trainer(heavy, [dance], tmp_path / "run", config=_config(pretrain_epochs=1, epochs=0))
    checks = []
    real = trainer.simulator.all_stand
    monkeypatch.setattr(trainer.simulator, "all_stand", lambda *a, **k: checks.append(1) or real(*a, **k))
    toppling = Trajectory.from_fps(heavy.joint_names, np.where(leg_mask(heavy), heavy.stand_pose, dance.angles))
    state = trainer.G.state_dict()
    digest = state_digest(state)
    assert digest == state_digest({k: v.clone() for k, v in state.items()})
    assert not trainer.margin.stands_for_best(trainer.simulator, [toppling], digest) and len(checks) == 1
    assert not trainer.margin.stands_for_best(trainer.simulator, [toppling], digest) and len(checks) == 1
    changed = {k: v + 1e-7 if v.is_floating_point() else v for k, v in state.items()}
    assert state_digest(changed) != digest
    trainer.margin.stands_for_best(trainer.simulator, [toppling], state_digest(changed))
    assert len(checks) == 2


def test_paper_mode_learns_to_stand_where_g_only_falls(tmp_path):
    """Issue 24: the paper's method alone (``--stages none``: no gate, no stages, no search), a
    short training on a biped whose arm swing topples it. G-only, fitted to the swing, falls; D,
    fitted to MuJoCo's falls, pushes G until the kept DanceHAT dance stands well longer."""
    from choreo.training.evaluate import evaluate

    robot = _biped_with_arms(tmp_path / "arms", hand_kg=0.35)
    dance = _swinging_dance(robot)
    cfg = TrainConfig.paper(seed=1, pretrain_epochs=60, epochs=40, windows_per_epoch=8, window_s=2.0, ramp_s=0.5,
                            d_steps=6, d_batch=16, buffer_size=128, threads=1, channels=8, d_hidden=16,
                            d_warmup_epochs=3, g_lr=2e-3, time_limit_s=0.0)
    trainer = Trainer(robot, [dance], tmp_path / "out", config=cfg)
    assert trainer.G.gate_head is None and trainer.stabilizer is None and trainer.D.support is not None
    trainer.run()
    table = evaluate(robot, [dance], tmp_path / "out", nthread=1, exported=False)["methods"]
    g_only, dancehat = table["g_only"]["completion_ratio"], table["dancehat"]["completion_ratio"]
    assert g_only < 0.2, g_only  # G-only imitates the swing and falls
    assert dancehat > g_only + 0.15, (g_only, dancehat)  # D's gradient alone made it stand longer
