"""Servo variants and the seeded servo ensemble (choreo.motion.servos), in real MuJoCo, and
``choreo simulate --servos ensemble``."""

from __future__ import annotations

import json
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from choreo.cli.main import main
from choreo.motion.servos import (
    GENERIC_RANGES,
    HULKS_KP,
    HULKS_TORQUE,
    ServoEnsemble,
    ServoVariant,
    delayed,
    fixed,
    margin_variants,
    play_on_ensemble,
    servo_ensemble,
    servo_model,
    servo_ranges,
    times,
)
from choreo.motion.simulation import Simulator
from choreo.motion.trajectory import Trajectory

SERVO_ARRAYS = ("actuator_gainprm", "actuator_biasprm", "actuator_forcerange", "dof_damping", "dof_armature",
                "dof_frictionloss", "dof_invweight0")


def _snapshot(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    return {name: getattr(model, name).copy() for name in SERVO_ARRAYS}


def _stand(robot, seconds: float = 1.0) -> Trajectory:
    frames = int(seconds * 100) + 1
    return Trajectory.from_fps(robot.joint_names, np.repeat(robot.stand_pose[None], frames, axis=0))


def _bow(robot, seconds: float) -> Trajectory:
    """Both hip pitches to -0.6 rad (NAO) in ``seconds`` from 0.5 s on, then held to 3 s."""
    t = np.arange(0.0, 3.0, 0.01)
    a = np.repeat(robot.stand_pose[None], len(t), axis=0)
    s = np.clip((t - 0.5) / seconds, 0.0, 1.0)
    for name in ("LHipPitch", "RHipPitch"):
        a[:, robot.joint_names.index(name)] -= 0.6 * (0.5 - 0.5 * np.cos(np.pi * s))
    return Trajectory(robot.joint_names, t, a)


@pytest.mark.parametrize("which", ["tiny", "nao", "op2"])
def test_members_are_built_from_the_robots_own_model_and_leave_it_untouched(which, tiny_robot, nao, op2):
    robot = {"tiny": tiny_robot, "nao": nao, "op2": op2}[which]
    before = _snapshot(robot.mj_model)
    ranges = servo_ranges(robot)
    kp = robot.mj_model.actuator_gainprm[:, 0].copy()
    torque = robot.mj_model.actuator_forcerange[:, 1].copy()
    for variant in servo_ensemble(robot, random_members=2):
        m = servo_model(robot, variant)
        assert m is not robot.mj_model
        assert (m.nq, m.nv, m.nu, m.nsensordata) == (robot.mj_model.nq, robot.mj_model.nv, robot.mj_model.nu,
                                                     robot.mj_model.nsensordata)
        if variant.kp.value is None:  # a scale of this robot's own gains
            np.testing.assert_allclose(m.actuator_gainprm[:, 0], kp * variant.kp.scale)
            np.testing.assert_allclose(m.actuator_biasprm[:, 1], -kp * variant.kp.scale)
        if variant.torque.value is None:
            np.testing.assert_allclose(m.actuator_forcerange[:, 1], torque * variant.torque.scale)
    sluggish = servo_model(robot, ranges.sluggish())
    dofs = robot.mj_model.jnt_dofadr[robot.mj_model.actuator_trnid[:, 0]]
    np.testing.assert_allclose(sluggish.dof_armature[dofs], robot.mj_model.dof_armature[dofs] * ranges.armature[1])
    for name, values in _snapshot(robot.mj_model).items():
        np.testing.assert_array_equal(values, before[name], err_msg=name)
    assert (ranges is GENERIC_RANGES) == (which == "tiny")
    played = play_on_ensemble(robot, _stand(robot, 0.3), servo_ensemble(robot, random_members=1))
    assert [m.variant.name for m in played] == [v.name for v in servo_ensemble(robot, random_members=1)]
    assert all(not m.result.unstable and m.result.duration_s > 0.29 for m in played)


def test_a_variant_with_the_robots_own_figures_plays_exactly_like_the_robot(tiny_robot):
    dance = _stand(tiny_robot, 1.0)
    same = ServoVariant("same", kp=times(1.0), torque=times(1.0))
    with Simulator(tiny_robot, nthread=1) as sim:
        own = sim.play(dance, stop_at_fall=False)
    with Simulator(tiny_robot, nthread=1, model=servo_model(tiny_robot, same)) as sim:
        copy = sim.play(dance, stop_at_fall=False)
    assert (own.fall_time_s, own.fall_reason) == (copy.fall_time_s, copy.fall_reason)


def _rise_time(robot, model: mujoco.MjModel, joint: str = "HeadYaw", step: float = 0.5) -> float:
    """Seconds until ``joint`` covers 63 % of a ``step`` rad command from the stand pose (robot held still:
    the free joint is frozen by re-posing the root each step)."""
    d = mujoco.MjData(model)
    start = robot.data_at(robot.stand_pose)
    d.qpos[:] = start.qpos
    target = robot.stand_pose.copy()
    j = robot.joint_names.index(joint)
    target[j] += step
    d.ctrl[:] = robot.ctrl_from_angles(target)
    adr = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)]
    root = start.qpos[:7].copy()
    for n in range(400):
        mujoco.mj_step(model, d)
        d.qpos[:7], d.qvel[:6] = root, 0.0
        if d.qpos[adr] - start.qpos[adr] >= 0.63 * step:
            return (n + 1) * model.opt.timestep
    return float("inf")


def test_a_variant_really_changes_the_dynamics(nao):
    own = _rise_time(nao, nao.mj_model)
    heavy = _rise_time(nao, servo_model(nao, ServoVariant("heavy", armature=times(5.0))))
    soft = _rise_time(nao, servo_model(nao, ServoVariant("soft", kp=times(0.3))))
    assert own < heavy and own < soft, (own, heavy, soft)
    assert heavy < float("inf") and soft < float("inf")


def test_latency_delays_the_command_and_keeps_the_frames():
    t = np.arange(0.0, 1.0, 0.01)
    dance = Trajectory(("a",), t, t[:, None].copy())
    late = delayed(dance, 0.04)
    np.testing.assert_array_equal(late.times, dance.times)
    np.testing.assert_allclose(late.angles[10:, 0], t[10:] - 0.04, atol=1e-12)
    np.testing.assert_allclose(late.angles[:4, 0], 0.0)
    assert delayed(dance, 0.0) is dance


def test_the_ensemble_is_seeded_and_holds_the_hulks_members_on_nao(nao, op2):
    assert servo_ensemble(nao, seed=3) == servo_ensemble(nao, seed=3)
    assert servo_ensemble(nao, seed=3) != servo_ensemble(nao, seed=4)
    members = {v.name: v for v in servo_ensemble(nao)}
    hulks, weak = members["HULKs servo figures"], members["HULKs dynamics, choreo torque"]
    assert hulks.kp == fixed(HULKS_KP) and hulks.torque == fixed(HULKS_TORQUE) and weak.torque.nominal
    assert members["nominal"].nominal
    assert not any(name.startswith("HULKs") for name in (v.name for v in servo_ensemble(op2)))
    ranges = servo_ranges(nao)
    for v in servo_ensemble(nao, random_members=20):
        if v.name.startswith("random"):
            assert ranges.kp[0] <= v.kp.scale <= ranges.kp[1]
            assert ranges.latency_s[0] <= v.latency_s <= ranges.latency_s[1]


def test_a_dance_that_stands_on_choreos_servos_can_fall_on_sluggish_ones(nao):
    results = {m.variant.name: m.result for m in play_on_ensemble(nao, _bow(nao, 1.0), servo_ensemble(nao, 0))}
    assert not results["nominal"].fell
    assert results["sluggish corner"].fell and results["HULKs dynamics, choreo torque"].fell


def test_simulate_servos_ensemble_prints_every_member_and_exits_3_if_one_falls(nao, tmp_path, capsys):
    stand, bow = tmp_path / "stand.npz", tmp_path / "bow.npz"
    _stand(nao, 1.0).with_metadata(robot="nao").save(stand)
    _bow(nao, 1.0).with_metadata(robot="nao").save(bow)
    assert main(["simulate", str(stand), "--robot", "nao", "--servos", "ensemble", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["members"]) == len(servo_ensemble(nao))
    assert all(m["completion_ratio"] == 1.0 for m in out["members"])
    assert main(["simulate", str(bow), "--robot", "nao"]) == 0  # choreo's own servos: it stands
    capsys.readouterr()
    assert main(["simulate", str(bow), "--robot", "nao", "--servos", "ensemble"]) == 3
    captured = capsys.readouterr()
    assert "sluggish corner" in captured.out and "HULKs servo figures" in captured.out
    stood = sum(not m.result.fell for m in play_on_ensemble(nao, _bow(nao, 1.0), servo_ensemble(nao)))
    assert f"nao: stood on {stood} of {len(servo_ensemble(nao))} servo models" in captured.err
    assert main(["simulate", str(bow), "--robot", "nao", "--servos", "ensemble", "--json"]) == 3
    fell = {m["member"]: m["fell"] for m in json.loads(capsys.readouterr().out)["members"]}
    assert fell["HULKs dynamics, choreo torque"] and not fell["nominal"]
    assert main(["simulate", str(stand), "--robot", "nao", "--servos", "fancy"]) == 2
    assert "--servos" in capsys.readouterr().err


def test_one_batch_on_several_servo_models_plays_each_as_its_own_simulator_would(nao):
    dance = _bow(nao, 1.0)
    variants = [v for v in servo_ensemble(nao, random_members=1) if v.name in ("nominal", "sluggish corner",
                                                                               "HULKs dynamics, choreo torque", "random 1")]
    together = ServoEnsemble(nao, variants)
    with Simulator(nao, nthread=2) as sim:
        batch = together.play(sim, dance)
    alone = []
    for variant, model in zip(variants, together.models):
        with Simulator(nao, nthread=1, model=model) as sim:
            alone.append(sim.play(delayed(dance, variant.latency_s)))
    assert [m.result.fall_time_s for m in batch.members] == [r.fall_time_s for r in alone]
    assert any(r.fell for r in alone) and not alone[0].fell  # the batch holds both outcomes
    assert not batch.passed and batch.worst.result.fall_time_s == min(r.fall_time_s for r in alone if r.fell)


def test_an_ensemble_led_by_the_member_a_dance_fell_on_finds_the_same_worst_member(nao):
    """``lead``: the member played first, alone; where it falls the others are played only until
    then (``partial``), and the verdict (the worst member, its fall) is the full batch's; where it
    stands, every member's result is the full batch's."""
    variants = [v for v in servo_ensemble(nao, random_members=1) if v.name in ("nominal", "sluggish corner",
                                                                               "HULKs dynamics, choreo torque", "random 1")]
    ensemble = ServoEnsemble(nao, variants)
    weak = [v.name for v in variants].index("HULKs dynamics, choreo torque")
    dance = _bow(nao, 1.0)
    with Simulator(nao, nthread=2) as sim:
        full = ensemble.play(sim, dance)
        led = ensemble.play(sim, dance, lead=weak)
        led_by_one_that_stands = ensemble.play(sim, dance, lead=0)
    assert full.worst.variant.name == led.worst.variant.name == "HULKs dynamics, choreo torque"
    assert led.worst.result.fall_time_s == full.worst.result.fall_time_s
    assert led.partial and not full.partial and not full.passed and not led.passed
    cut = led.members[0].result  # the nominal model stands: played only until the lead's fall
    assert not cut.fell and cut.simulated_s < full.members[0].result.simulated_s
    fall_s, period = full.worst.result.fall_time_s, sim.control_period
    assert fall_s <= cut.simulated_s <= fall_s + 2 * period + 1e-9
    assert not led_by_one_that_stands.partial
    assert [m.result.fall_time_s for m in led_by_one_that_stands.members] == \
        [m.result.fall_time_s for m in full.members]
    assert [m.result.simulated_s for m in led_by_one_that_stands.members] == \
        [m.result.simulated_s for m in full.members]


def test_an_ensemble_resumed_from_an_earlier_play_gives_every_member_a_fresh_plays_result(nao):
    """``resume``: each member (its own latency and scene) starts from the earlier play's states where
    its controls are still the same; the results are those of a fresh play. ``first_fall``: every
    member stops after the chunk of the first fall, which is the full play's worst."""
    variants = [v for v in servo_ensemble(nao, random_members=1) if v.name in ("nominal", "sluggish corner",
                                                                               "HULKs dynamics, choreo torque", "random 1")]
    ensemble = ServoEnsemble(nao, variants)
    still = _stand(nao, 5.0)
    bow = _bow(nao, 1.0)
    angles = still.angles.copy()
    angles[200:500] += bow.angles - nao.stand_pose  # the bow from 2 s on
    angles[500] = angles[499]
    late_bow = Trajectory(nao.joint_names, still.times, angles)
    with Simulator(nao, nthread=2) as sim:
        base = ensemble.play(sim, still, keep=True)
        fresh = ensemble.play(sim, late_bow)
        resumed = ensemble.play(sim, late_bow, resume=[base], keep=True)
        first = ensemble.play(sim, late_bow, first_fall=True)
    assert base.passed and not fresh.passed
    assert [m.result.fall_time_s for m in resumed.members] == [m.result.fall_time_s for m in fresh.members]
    assert [m.result.fall_reason for m in resumed.members] == [m.result.fall_reason for m in fresh.members]
    assert all(m.result.snapshots.digests[:2] == b.result.snapshots.digests[:2]
               for m, b in zip(resumed.members, base.members))
    assert first.partial and first.worst.variant.name == fresh.worst.variant.name
    assert first.worst.result.fall_time_s == fresh.worst.result.fall_time_s
    assert max(m.result.simulated_s for m in first.members) < max(m.result.simulated_s for m in fresh.members)


@pytest.mark.slow
def test_a_dance_that_falls_on_hulks_servos_is_repaired_never_exported_as_verified(nao, tmp_path):
    """The demo song looped to 45 s on the shipped NAO model: checked on choreo's servos alone it is
    exported as verified and falls on the HULKs-dynamics servo model; checked on the ensemble (the
    default) the exported file stands on every member, as its metadata says."""
    from pathlib import Path

    import soundfile as sf

    from choreo.dance.pipeline import dance_ensemble, make_dance
    from choreo.export.for_robot import read_dance_for

    samples, rate = sf.read(Path(__file__).resolve().parents[1] / "examples" / "demo.ogg", dtype="float32")
    demo = tmp_path / "demo_45s.wav"
    sf.write(demo, np.tile(samples, 2)[:45 * rate], rate)  # the 24 s song itself stands on every member
    nominal = make_dance(demo, nao, tmp_path / "nominal.json", verify="nominal")
    assert nominal.verified and nominal.extra["servo_check"] == {"servos": "nominal"}
    played = play_on_ensemble(nao, read_dance_for(nao, tmp_path / "nominal.json")[0], dance_ensemble(nao), nthread=2)
    fell = {m.variant.name for m in played if m.result.fell}
    assert "HULKs dynamics, choreo torque" in fell  # verified on choreo's servos only: not enough
    report = make_dance(demo, nao, tmp_path / "ensemble.json")
    check = report.extra["servo_check"]
    assert report.verified and check["servos"] == "ensemble" and check["passed"]
    assert {m["member"] for m in check["members"]} >= {"nominal", "HULKs servo figures", "HULKs dynamics, choreo torque",
                                                       "perturbed 1", "perturbed 2"}
    assert set(check["perturbations"]) == {"friction", "mass", "torso", "kp", "damping", "latency"}
    played = play_on_ensemble(nao, read_dance_for(nao, tmp_path / "ensemble.json")[0], dance_ensemble(nao), nthread=2)
    assert not [m.variant.name for m in played if m.result.fell]  # the file as written stands on every member
    saved = json.loads((tmp_path / "ensemble.json").read_text())
    assert json.dumps(saved).count("HULKs dynamics, choreo torque") >= 1  # the file names the servo models


def test_margin_variants_stay_inside_the_narrowed_ranges(op2):
    ranges = servo_ranges(op2)
    assert ranges.narrowed(1.0) == replace(ranges, source=ranges.narrowed(1.0).source)
    nominal = ranges.narrowed(0.0)
    assert nominal.kp == (1.0, 1.0) and nominal.latency_s == (0.0, 0.0)
    half = ranges.narrowed(0.5)
    assert half.kp == pytest.approx((ranges.kp[0] ** 0.5, ranges.kp[1] ** 0.5))
    members = margin_variants(op2, 5, 0.5, seed=3)
    assert members == margin_variants(op2, 5, 0.5, seed=3) and len({m.describe() for m in members}) == 5
    for m in members:
        assert half.kp[0] - 1e-3 <= m.kp.scale <= half.kp[1] + 1e-3
        assert half.torque[0] - 1e-3 <= m.torque.scale <= half.torque[1] + 1e-3
        assert 0.0 <= m.latency_s <= half.latency_s[1]
