"""The learner: G and D, the losses of Eq. 9-11, training with MuJoCo in the loop, checkpoints,
resuming, metrics, Table II, and the CLI's handling of bad input. Real torch, real MuJoCo."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from choreo.cli.main import main as cli_main
from choreo.errors import CheckpointError, ChoreoError
from choreo.model.checkpoint import MODEL_FILE, STATE_FILE, load_model, load_training_state
from choreo.model.discriminator import Discriminator, DiscriminatorConfig
from choreo.model.generate import dance_angles, generate
from choreo.model.generator import Generator, GeneratorConfig, generate_angles
from choreo.motion.simulation import Simulator
from choreo.robot import load_robot
from choreo.signal import gaussian_kernel
from choreo.training import metrics
from choreo.training.data import TrainingDance, training_dances
from choreo.training.evaluate import evaluate
from choreo.training.losses import (
    BetaRule,
    discriminator_loss,
    fall_labels,
    generator_loss,
    similarity_loss,
    stability_loss,
)
from choreo.training.networks import build_discriminator
from choreo.training.replay import ReplayBuffer
from choreo.body.support import leg_mask
from choreo.training.config import TrainConfig
from choreo.training.trainer import Trainer

CLIP_S = 6.0


@pytest.fixture(scope="module")
def clip(nao, shared) -> TrainingDance:
    """A real 6 s training pair: Tang 2018 DANCE_C_2 retargeted onto NAO, with its music features."""
    from choreo.retarget import Retargeter
    from choreo.training.prepared import find_sequences, prepare_sequence

    seq = find_sequences(shared / "reference" / "dance" / "tang2018" / "DANCE_C_2")[0]
    prepared, _ = prepare_sequence(seq, Retargeter(nao))
    return training_dances([prepared], nao)[0].crop(20.0, CLIP_S)


_TINY = dict(seed=3, pretrain_epochs=30, epochs=3, windows_per_epoch=6, window_s=2.0, ramp_s=0.5,
             d_steps=6, d_batch=8, buffer_size=64, threads=1, channels=16, d_hidden=16)


def _tiny_config(**kw) -> TrainConfig:
    return TrainConfig(**{**_TINY, **kw})


# --- Eq. 11 and the losses ------------------------------------------------------------------
def test_beta_rule_is_eq_11():
    d = torch.tensor([0.0, 0.2, 0.4, 0.41, 0.9, 1.0], requires_grad=True)
    beta = BetaRule()(d)
    expected = 0.2 * (torch.tensor([0.0, 0.0, 0.0, 0.41, 0.9, 1.0]) + 1e-3)
    assert torch.allclose(beta, expected)
    assert not beta.requires_grad  # a weight, not a gradient path
    custom = BetaRule(omega=1.0, delta=0.5, epsilon=0.0)(torch.tensor([0.49, 0.51]))
    assert torch.allclose(custom, torch.tensor([0.0, 0.51]))


def test_generator_and_discriminator_losses():
    gen = torch.zeros(2, 5, 3)
    human = torch.ones(2, 5, 3)
    assert similarity_loss(gen, human).item() == pytest.approx(1.0)
    # a mask keeps padding out: dance 2 only has 2 frames, both with error 2
    human2 = human.clone()
    human2[1, :2] = 2.0
    mask = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 0, 0, 0]], dtype=torch.float32)
    assert similarity_loss(gen, human2, mask).item() == pytest.approx((1.0 + 4.0) / 2)
    # stability term: -mean beta_t log(1 - D_t); confident "stable" costs ~0
    logits = torch.tensor([[-20.0, -20.0], [3.0, 3.0]])
    p = torch.sigmoid(logits)
    stab = stability_loss(p, logits=logits)
    manual = -(BetaRule()(p) * torch.log1p(-p)).mean(dim=1).mean()
    assert stab.item() == pytest.approx(manual.item(), rel=1e-5)
    total, sim, stab2 = generator_loss(torch.zeros(2, 2, 1), torch.zeros(2, 2, 1), p, logits=logits)
    assert sim.item() == 0 and total.item() == pytest.approx(stab2.item())
    # Eq. 10 is the per-frame BCE against the step function F_t of Eq. 2
    labels = fall_labels(torch.tensor([1, 2]), 2)
    assert labels.tolist() == [[0.0, 1.0], [0.0, 0.0]]
    bce = discriminator_loss(logits, labels)
    manual = torch.nn.functional.binary_cross_entropy(p, labels)
    assert bce.item() == pytest.approx(manual.item(), rel=1e-4)


# --- G -----------------------------------------------------------------------------------
def test_generator_stays_inside_limits(nao):
    g = Generator(GeneratorConfig(joints=nao.dof, channels=16), nao.lower, nao.upper, init_pose=nao.stand_pose)
    with torch.no_grad():
        for scale in (0.0, 1.0, 1e4):
            y = g(torch.randn(2, 300, 18) * scale)
            assert torch.all(y >= torch.as_tensor(nao.lower, dtype=torch.float32) - 1e-6)
            assert torch.all(y <= torch.as_tensor(nao.upper, dtype=torch.float32) + 1e-6)
        # untrained, it starts near the stand pose
        y0 = g(torch.zeros(1, 100, 18))[0].numpy()
        assert np.abs(y0 - nao.stand_pose).max() < 0.3


@settings(max_examples=12, deadline=None)
@given(frames=st.integers(1, 1500), chunk=st.integers(4, 700), seed=st.integers(0, 2**16),
       smoothing=st.sampled_from([0.0, 6.0]), fade_in=st.sampled_from([0.0, 150.0]), after_clip=st.booleans(),
       gate_kernel=st.sampled_from([0, 5]))
def test_generate_in_chunks_equals_one_pass(frames, chunk, seed, smoothing, fade_in, after_clip, gate_kernel):
    torch.manual_seed(0)
    config = GeneratorConfig(joints=4, channels=8, leg_smoothing=smoothing, fade_in=fade_in, filter_after_clip=after_clip,
                             gate_kernel=gate_kernel)
    g = Generator(config, -np.ones(4), np.ones(4))
    g.set_smoothed_joints(np.array([False, True, True, False]))
    f = np.random.default_rng(seed).normal(size=(frames, 18)).astype(np.float32)
    whole = generate_angles(g, f, chunk_frames=10**7)
    chunked = generate_angles(g, f, chunk_frames=chunk)
    assert chunked.shape == (frames, 4)
    np.testing.assert_allclose(chunked, whole, atol=1e-5)


def test_generation_gives_the_same_bits_on_any_torch_thread_count(nao):
    """A dance near the edge of balance stands or falls on G's last float32 bits, which change with
    torch's thread count: generation runs on GENERATION_THREADS whatever the caller set."""
    from choreo.model.checkpoint import default_checkpoint, load_model

    g = load_model(default_checkpoint("nao"), nao).generator("dancehat")
    f = np.random.default_rng(5).normal(size=(2000, 18)).astype(np.float32)
    before = torch.get_num_threads()
    try:
        seen = []
        for threads in (1, 3):
            torch.set_num_threads(threads)
            seen.append(generate_angles(g, f))
            assert torch.get_num_threads() == threads  # the caller's setting is restored
        np.testing.assert_array_equal(seen[0], seen[1])
    finally:
        torch.set_num_threads(before)


def test_motion_gate_reads_the_pose_without_shaping_it():
    """``gate_kernel`` > 0: the gate is a conv over G's own pose; its gradient trains the gate
    but does not reach the pose head, and two songs whose poses agree get the same gate."""
    torch.manual_seed(0)
    g = Generator(GeneratorConfig(joints=4, channels=8, gate_kernel=5), -np.ones(4), np.ones(4))
    with torch.no_grad():
        g.gate_head.weight.normal_()  # a gate that depends visibly on the motion
    f = torch.randn(1, 400, 18)
    pose, gate = g.parts(f)
    gate.sum().backward()
    assert g.head.weight.grad is None or float(g.head.weight.grad.abs().max()) == 0.0
    assert float(g.gate_head.weight.grad.abs().max()) > 0
    assert float(gate.detach().std()) > 1e-3
    with torch.no_grad():
        g.head.weight.zero_()  # every song now has the same (constant) pose ...
        _, gate_a = g.parts(f)
        _, gate_b = g.parts(torch.randn(1, 400, 18))
    torch.testing.assert_close(gate_a, gate_b)  # ... and so the same gate


def test_leg_smoothing_low_passes_only_the_smoothed_joints():
    J, T = 5, 800
    mask = np.array([False, True, True, False, False])
    g = Generator(GeneratorConfig(joints=J, channels=8, leg_smoothing=10.0), -3 * np.ones(J), 3 * np.ones(J),
                  base_pose=np.zeros(J))
    plain = Generator(GeneratorConfig(joints=J, channels=8), -3 * np.ones(J), 3 * np.ones(J), base_pose=np.zeros(J))
    g.set_smoothed_joints(mask)
    rng = np.random.default_rng(0)
    pose = torch.from_numpy(rng.normal(0, 0.3, (1, T, J)).astype(np.float32)) + 0.5  # noise on an offset
    with torch.no_grad():
        out, raw = g.compose(pose, None)[0].numpy(), plain.compose(pose, None)[0].numpy()
    np.testing.assert_array_equal(out[:, ~mask], raw[:, ~mask])  # the other joints untouched
    assert np.all(out[:, mask].std(axis=0) < 0.25 * raw[:, mask].std(axis=0))  # white noise: 0.17 in theory
    np.testing.assert_allclose(out[:, mask].mean(axis=0), raw[:, mask].mean(axis=0), atol=0.02)  # the offset kept
    # the filter is a Gaussian convolution with the ends held, in float64 too (the base-pose check)
    kernel, half = gaussian_kernel(10.0), gaussian_kernel(10.0).size // 2
    reference = raw.astype(np.float64)
    for j in np.flatnonzero(mask):
        reference[:, j] = np.convolve(np.pad(reference[:, j], half, mode="edge"), kernel, mode="valid")
    np.testing.assert_allclose(out, reference, atol=1e-5)
    deviation = torch.from_numpy(raw.astype(np.float64))[None]
    np.testing.assert_allclose(g.smooth(deviation)[0].numpy(), reference, atol=1e-12)
    # a generator saved before the filter existed loads with nothing smoothed
    state = {k: v for k, v in g.state_dict().items() if k != "smoothed"}
    old = Generator.from_state(g.spec()["config"], state)
    assert not bool(old.smoothed.any())


def test_leg_filter_after_the_clip_stays_inside_the_limits_without_kinks():
    J, T = 3, 600
    legs = np.array([False, True, True])
    t = np.arange(T) / 100.0
    pose = torch.from_numpy(np.stack([np.zeros(T), 1.5 * np.sin(2 * np.pi * t), 1.2 * np.cos(np.pi * t)], 1)
                            .astype(np.float32))[None]  # the legs swing past their +-1 rad limits
    outs = {}
    for after in (False, True):
        g = Generator(GeneratorConfig(joints=J, channels=8, leg_smoothing=10.0, filter_after_clip=after),
                      -np.ones(J), np.ones(J), base_pose=np.zeros(J))
        g.set_smoothed_joints(legs)
        with torch.no_grad():
            outs[after] = g.compose(pose, None)[0].double().numpy()
    for out in outs.values():
        assert np.all(np.abs(out) <= 1.0 + 1e-6)
    kink = {after: np.abs(np.diff(out[:, legs], 2, axis=0)).max() * 1e4 for after, out in outs.items()}  # rad/s^2
    assert kink[True] < 0.25 * kink[False]  # the clip's corners are filtered away


_FADE_LEGS = np.array([False, True, True, False, True])
_FADE_BASE = np.array([0.1, -0.2, 0.3, 0.0, 0.05])


def _faded_and_plain(T: int, fade: float, seed: int,
                     **config) -> tuple[Generator, np.ndarray, np.ndarray, torch.Tensor]:
    """A G fading in over ``fade`` frames (``config`` added), its output and a copy's without the
    fade, on random music."""
    J = len(_FADE_BASE)
    torch.manual_seed(0)
    g = Generator(GeneratorConfig(joints=J, channels=8, fade_in=fade, **config), -np.ones(J), np.ones(J),
                  base_pose=_FADE_BASE)
    plain = Generator(GeneratorConfig(joints=J, channels=8), -np.ones(J), np.ones(J), base_pose=_FADE_BASE)
    plain.load_state_dict(g.state_dict())
    g.set_smoothed_joints(_FADE_LEGS)
    plain.set_smoothed_joints(_FADE_LEGS)
    f = torch.from_numpy(np.random.default_rng(seed).normal(size=(1, T, 18)).astype(np.float32))
    with torch.no_grad():
        return g, g(f)[0].numpy(), plain(f)[0].numpy(), f


def test_fade_in_starts_the_legs_at_the_base_pose():
    T, fade, legs, base = 600, 200.0, _FADE_LEGS, _FADE_BASE
    g, out, raw, f = _faded_and_plain(T, fade, seed=1)
    with torch.no_grad():
        later = g(f, start_frame=int(fade))[0].numpy()  # a crop that starts after the fade
    np.testing.assert_allclose(out[0, legs], base[legs], atol=1e-6)  # the song starts on the base legs
    np.testing.assert_array_equal(out[:, ~legs], raw[:, ~legs])  # the rest of the body dances at once
    np.testing.assert_allclose(out[int(fade):], raw[int(fade):], atol=1e-6)  # full motion after the fade
    np.testing.assert_allclose(later, raw, atol=1e-6)
    share = (out[:, legs] - base[legs]) / (raw[:, legs] - base[legs])
    ok = np.abs(raw[:, legs] - base[legs]) > 1e-3
    x = np.arange(T)[:, None] / fade
    expected = np.where(x < 1, x * x * (3 - 2 * x), 1.0) * np.ones((1, legs.sum()))
    np.testing.assert_allclose(share[ok], expected[ok], atol=1e-3)  # a smooth step from 0 to 1


def test_fade_body_starts_the_whole_dance_at_the_base_pose():
    T, fade, legs, base = 400, 150.0, _FADE_LEGS, _FADE_BASE
    _, out, raw, _ = _faded_and_plain(T, fade, seed=2, fade_body=True)
    np.testing.assert_allclose(out[0], base, atol=1e-6)  # every joint starts on the base pose
    np.testing.assert_allclose(out[int(fade):], raw[int(fade):], atol=1e-6)
    half = int(fade / 2)  # the smooth step is at 1/2 half-way
    np.testing.assert_allclose(out[half, ~legs] - base[~legs], 0.5 * (raw[half, ~legs] - base[~legs]), atol=1e-6)
    assert TrainConfig().fade_body and not TrainConfig.from_dict({}).fade_body  # new trainings; old configs keep theirs


def test_generate_long_song_and_bad_features():
    g = Generator(GeneratorConfig(joints=3, channels=8), -np.ones(3), np.ones(3))
    ten_minutes = np.zeros((60_000, 18), np.float32)
    out = generate(g, ten_minutes)
    assert out.shape == (60_000, 3) and np.all(np.isfinite(out))
    with pytest.raises(ChoreoError):
        generate(g, np.zeros((100, 5), np.float32))
    with pytest.raises(ChoreoError):
        generate(g, np.full((100, 18), np.nan, np.float32))


# --- D on real falls ---------------------------------------------------------------------
def _labelled_dances(robot, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n 3 s dances, half calm (stand pose, small arm waves) and half wild leg swings; simulated."""
    rng = np.random.default_rng(seed)
    T = 300
    t = np.arange(T)[:, None] / 100
    legs = leg_mask(robot)
    dances = []
    for i in range(n):
        freq = rng.uniform(0.3, 1.2, size=robot.dof)
        phase = rng.uniform(0, 2 * np.pi, size=robot.dof)
        wave = np.sin(2 * np.pi * freq * t + phase)
        amp = np.where(legs, 0.01, 0.3) if i % 2 == 0 else np.where(legs, rng.uniform(0.5, 0.9), 0.3)
        ramp = np.clip(t / 0.5, 0, 1)
        dances.append(np.clip(robot.stand_pose + ramp * amp * wave, robot.lower, robot.upper))
    angles = np.stack(dances)
    with Simulator(robot, nthread=1) as sim:
        results = sim.play_angles(angles)
    falls = np.array([int(np.argmax(r.fallen)) if r.fell else T for r in results])
    return angles, falls


@pytest.mark.slow
def test_discriminator_learns_to_predict_falls(nao):
    torch.manual_seed(0)
    train_x, train_f = _labelled_dances(nao, 24, seed=1)
    test_x, test_f = _labelled_dances(nao, 16, seed=2)
    assert (train_f < 300).sum() >= 6 and (train_f == 300).sum() >= 6  # both classes are really there
    d = Discriminator(DiscriminatorConfig(joints=nao.dof, hidden=32), nao.lower, nao.upper, nao.velocity_limit)
    opt = torch.optim.Adam(d.parameters(), lr=1e-2)
    x = torch.tensor(train_x, dtype=torch.float32)
    y = fall_labels(torch.tensor(train_f), 300)
    first = None
    for _ in range(60):
        loss = discriminator_loss(d.logits(x), y)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first
    with torch.no_grad():
        pred = d(torch.tensor(test_x, dtype=torch.float32)) > 0.5
    truth = fall_labels(torch.tensor(test_f), 300).bool()
    frame_accuracy = (pred == truth).float().mean().item()
    dance_accuracy = (pred.any(dim=1) == truth.any(dim=1)).float().mean().item()
    assert frame_accuracy >= 0.9
    assert dance_accuracy >= 0.9


# --- training end to end ----------------------------------------------------------------
@pytest.fixture(scope="module")
def trained(nao, clip, tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    trainer = Trainer(nao, [clip], out, _tiny_config())
    summary = trainer.run()
    return out, trainer, summary


@pytest.mark.slow
def test_tiny_training_losses_move_the_right_way(trained, nao, clip):
    out, trainer, summary = trained
    pre = [h for h in trainer.progress.history if h["phase"] == "pretrain"]
    adv = [h for h in trainer.progress.history if h["phase"] == "adversarial"]
    assert len(pre) == 30 and len(adv) == 3
    assert pre[-1]["mse"] < 0.5 * pre[0]["mse"]  # L_sim pre-training imitates p^H
    for h in adv:
        assert 0.0 <= h["completion_ratio"] <= 1.0 and h["bce"] >= 0 and h["d_loss"] > 0
    # D fitted the simulated labels: lower BCE on its replay buffer than an untrained D
    slots = np.arange(len(trainer.buffer))
    x, y, m = trainer.buffer.batch(slots)
    fresh = build_discriminator(nao, trainer.config, torch.device("cpu"))
    with torch.no_grad():
        assert discriminator_loss(trainer.D.logits(x), y, m) < discriminator_loss(fresh.logits(x), y, m)
    # G's stability gradient lowers D's fall prediction on G's own dance
    g = copy.deepcopy(trainer.G)
    feats = trainer.data.features[0]
    before = stability_loss(trainer.D(g(feats)), beta=torch.ones(1)).item()
    opt = torch.optim.SGD(g.parameters(), lr=0.05)
    for _ in range(3):
        loss = stability_loss(trainer.D(g(feats)), beta=torch.ones(1))
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < before or before < 1e-4
    # files: model, training state, metrics log, plot
    for name in (MODEL_FILE, STATE_FILE, "metrics.jsonl", "training.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 33
    assert (out / "training.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # D as a fall predictor, on each epoch's windows before it was fitted to them
    figures = summary["fall_prediction"]
    assert figures["epochs"] == 3 and figures["frames"] == sum(np.asarray(h).sum() for h in trainer.progress.d_histograms)
    assert figures["frames"] > 0 and 0.0 <= figures["fallen_share"] <= 1.0
    assert sum(r["frames"] for r in figures["reliability"]) == figures["frames"]
    assert all("d_auc" in h for h in adv)
    assert (out / "fall_prediction.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert load_model(out, nao).summary["fall_prediction"]["frames"] == figures["frames"]  # in the checkpoint


def _without_clock(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in ("elapsed_s", "timing")}


@pytest.mark.slow
def test_the_same_seed_gives_the_same_metrics(trained, nao, clip, tmp_path):
    """A second training with the same seed, its MuJoCo batches on 2 threads instead of 1, repeats
    every logged figure and every weight of the first; another seed does not."""
    _, first, _ = trained
    again = Trainer(nao, [clip], tmp_path / "again", _tiny_config(threads=2))
    again.run()
    assert [_without_clock(h) for h in again.progress.history] == [_without_clock(h) for h in first.progress.history]
    for (k, v), w in zip(first.G.state_dict().items(), again.G.state_dict().values()):
        assert torch.equal(v, w), k
    other = Trainer(nao, [clip], tmp_path / "other", _tiny_config(seed=4, pretrain_epochs=3, epochs=0))
    other.run()
    assert [h["mse"] for h in other.progress.history] != [h["mse"] for h in first.progress.history[:3]]


@pytest.mark.slow
def test_checkpoint_round_trip(trained, nao, clip):
    out, trainer, summary = trained
    model = load_model(out, nao)
    assert model.robot == "nao" and model.joint_names == nao.joint_names
    np.testing.assert_allclose(model.lower, nao.lower)
    assert set(model.generators) == {"dancehat", "g_only", "latest"}
    g = model.generator("latest")
    for k, v in trainer.G.state_dict().items():
        assert torch.equal(g.state_dict()[k], v.cpu()), k
    a = generate(out / MODEL_FILE, clip.features)
    b = dance_angles(model.generator("dancehat"), clip.features, model.stages, robot=nao)
    np.testing.assert_array_equal(a, b)
    assert a.shape == clip.angles.shape
    assert np.all(a >= nao.lower - 1e-6) and np.all(a <= nao.upper + 1e-6)
    state = load_training_state(out, nao)
    assert state["adversarial_done"] == 3 and len(state["history"]) == 33
    # a checkpoint for another robot is refused
    op2 = load_robot("op2")
    with pytest.raises(CheckpointError, match="nao"):
        load_model(out, op2)
    with pytest.raises(CheckpointError):
        load_training_state(out, op2)
    broken = out.parent / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        load_model(broken)


@pytest.mark.slow
def test_evaluate_table_ii(trained, nao, clip):
    out, _, _ = trained
    result = evaluate(nao, [clip], out, nthread=1)
    assert set(result["methods"]) == {"direct", "g_only", "dancehat"}
    for m in result["methods"].values():
        assert set(m) == {"mse", "completion_ratio", "beat_alignment", "motion_ratio"}
        assert 0.0 <= m["completion_ratio"] <= 1.0
    assert result["methods"]["direct"]["mse"] == 0.0
    assert result["methods"]["direct"]["motion_ratio"] == pytest.approx(1.0)
    assert result["methods"]["direct"]["completion_ratio"] < 1.0  # the raw human dance falls (paper: 2.22 %)
    assert result["per_dance"][0]["name"] == clip.name
    exported = result["exported"]  # DanceHAT as 'choreo dance' writes it
    assert set(exported) == {"mse", "completion_ratio", "beat_alignment", "motion_ratio"}
    assert 0.0 <= exported["completion_ratio"] <= 1.0 and exported["mse"] > 0.0
    assert result["per_dance"][0]["exported"]["mse"] == pytest.approx(exported["mse"])
    robust = evaluate(nao, [clip], out, nthread=1, robust=2, exported=False)
    assert robust["robust"]["copies"] == 2
    for m, figures in robust["methods"].items():
        assert figures["completion_ratio"] == pytest.approx(result["methods"][m]["completion_ratio"])
        assert 0.0 <= figures["robust_completion"] <= 1.0 and figures["robust_complete"] in (0.0, 0.5, 1.0)
    assert robust["methods"]["direct"]["robust_complete"] == 0.0  # the raw human dance falls on the copies too


def test_the_stages_ablation_reproduces_table_ii_at_all_and_strips_the_stages_at_none(trained, nao, clip):
    from choreo.training.ablation import ablation, level_stages, parse_levels

    out, _, _ = trained
    model = load_model(out, nao)
    table = evaluate(nao, [clip], model, nthread=1, exported=False)
    result = ablation(nao, [clip], model, ("none", "planting", "all"), nthread=1)
    assert list(result["levels"]) == ["none", "planting", "all"]
    for which in ("g_only", "dancehat"):
        assert result["levels"]["all"][which]["mse"] == pytest.approx(table["methods"][which]["mse"])
        assert result["levels"]["all"][which]["completion_ratio"] == pytest.approx(
            table["methods"][which]["completion_ratio"])
    assert result["levels"]["none"]["support_map"] is False and not any(result["levels"]["none"]["stages"].values())
    assert result["levels"]["planting"]["stages"]["plant_feet"] is True
    assert result["levels"]["none"]["dancehat"]["mse"] != pytest.approx(result["levels"]["planting"]["dancehat"]["mse"])
    assert level_stages("all", model.stages)[1] == model.stages
    with pytest.raises(ValueError, match="known: none, support, planting, balance, all"):
        parse_levels("none,bogus")


def test_evaluate_stages_names_a_bad_level(tmp_path, capsys):
    assert cli_main(["evaluate", "--robot", "nao", "--stages", "none,bogus", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "bogus" in err and "known: none, support" in err and "Traceback" not in err


def test_exported_dance_keeps_the_limits_on_the_dance_frames(nao):
    """The exported dance: on the dance's own frames, inside the joint and velocity limits, and
    its trajectory runs on past them (the ramp back to the stand pose)."""
    from choreo.motion.safety import SafetyLimits
    from choreo.training.evaluate import exported_dance

    rng = np.random.default_rng(3)
    wild = rng.uniform(nao.lower, nao.upper, size=(300, nao.dof))  # far beyond any velocity limit
    safe, angles = exported_dance(nao, wild)
    limits = SafetyLimits.for_robot(nao)
    assert angles.shape == wild.shape
    assert safe.duration_s > (len(wild) - 1) / 100
    assert np.all(angles >= nao.lower - 1e-9) and np.all(angles <= nao.upper + 1e-9)
    assert np.all(np.abs(np.diff(angles, axis=0)) * 100 <= limits.velocity + 1e-6)
    assert np.mean((angles - wild) ** 2) > 0.1  # the limits changed the dance


def test_double_support_map_and_leg_gate_start(nao, clip, tmp_path):
    """G's legs move through the support map computed at the base pose, and the adversarial phase
    starts with the leg gate at a share of ``base_margin`` and the body's gate at one of the start values."""
    from choreo.body.support import support_projector

    trainer = Trainer(nao, [clip], tmp_path, _tiny_config(pretrain_epochs=2, epochs=1, windows_per_epoch=2,
                                                          base_fractions=(0.5,), base_margin=0.3,
                                                          gate_start_refine_steps=0))
    trainer.run()
    support = trainer.G.support.numpy().astype(np.float64)
    np.testing.assert_allclose(support, support_projector(nao, trainer.base), atol=1e-5)
    legs = leg_mask(nao)
    assert np.trace(support[np.ix_(legs, legs)]) == pytest.approx(3.0, abs=1e-3)  # NAO: 3 of 11 leg directions
    first = [h for h in trainer.progress.history if h["phase"] == "adversarial"][0]
    assert min(abs(trainer.progress.leg_gate_start - v) for v in (0.3, 0.225, 0.15, 0.075)) < 1e-9
    assert first["gate_legs"] == pytest.approx(trainer.progress.leg_gate_start, abs=0.05)
    assert trainer.progress.body_gate_start in (0.95, 0.85, 0.75)
    assert first["gate_body"] == pytest.approx(trainer.progress.body_gate_start, abs=0.05)
    plain = Trainer(nao, [clip], tmp_path / "plain", _tiny_config(pretrain_epochs=1, epochs=0, double_support=False,
                                                                  base_fractions=(0.5,)))
    plain.close()
    np.testing.assert_array_equal(plain.G.support.numpy(), np.eye(nao.dof))


def test_gate_start_bisects_upward_to_a_share_that_stands(nao, clip, tmp_path):
    """With ``gate_start_refine_steps`` n the leg gate starts at a share on the bisection grid
    between the first standing share of the coarse grid and 1, at which the clip stands."""
    steps = 3
    cfg = _tiny_config(pretrain_epochs=2, epochs=0, base_fractions=(0.5,), base_margin=0.3,
                       gate_start_refine_steps=steps)
    trainer = Trainer(nao, [clip], tmp_path, cfg)
    for _ in range(cfg.pretrain_epochs):
        trainer.pretrain_epoch()
    legs = torch.from_numpy(leg_mask(nao))
    share, body = trainer.progress.leg_gate_start, trainer.progress.body_gate_start
    gate = torch.sigmoid(trainer.G.gate_head.bias.detach())
    assert torch.allclose(gate[legs], torch.tensor(share), atol=1e-6)
    assert torch.allclose(gate[~legs], torch.tensor(body), atol=1e-6)
    coarse = [s for s in (0.3, 0.225, 0.15, 0.075) if s <= share + 1e-9]
    assert coarse, share
    start = coarse[0]
    ticks = [start + k * (1.0 - start) / 2 ** steps for k in range(2 ** steps)]
    assert min(abs(share - t) for t in ticks) < 1e-9
    assert share > start  # the 6 s clip stands with more leg motion than the coarse grid's 0.3
    assert trainer._gate_stands(body, share)
    trainer.close()


def test_stability_songs_are_simulated_but_not_imitated(nao, clip, tmp_path):
    """``stability_tempos``: the clip's music at another tempo is danced by G, simulated with the
    training dance and sampled for D's windows, without entering L_sim."""
    cfg = _tiny_config(pretrain_epochs=2, epochs=2, windows_per_epoch=8, base_fractions=(0.5,),
                       stability_tempos=(1.25,), d_warmup_epochs=0)
    trainer = Trainer(nao, [clip], tmp_path, cfg)
    (song,) = trainer.data.stability_features
    assert song.shape[1] == round(clip.frames / 1.25)
    records = [trainer.pretrain_epoch() for _ in range(2)]
    records.append(trainer.adversarial_epoch())
    outs, stab_outs, _ = trainer.generate_for_training()
    trainer.close()
    assert len(outs) == 1 and len(stab_outs) == 2 and stab_outs[1].shape[0] == song.shape[1]
    assert len(trainer.progress.last_falls) == 2
    record = records[-1]
    assert 0.0 <= record["stability_song_completion"] <= 1.0
    assert len(record["completion"]) == 1  # Table II's completion: the training dance only
    # the stable flag covers both: it is set only when the clip and the song both stood
    song_stood = trainer.progress.last_falls[1] is None
    assert record["stable"] == (song_stood and trainer.progress.last_falls[0] is None)
    with pytest.raises(ValueError, match="exclude"):
        Trainer(nao, [clip], tmp_path / "both", _tiny_config(stability_tempos=(1.1,), human_variant_share=0.5))


def test_judged_as_exported_mujoco_and_d_see_the_dance_inside_the_speed_bounds_and_l_sim_does_not(nao, clip,
                                                                                                tmp_path):
    """``judge_as_exported``: the whole dances MuJoCo plays and D's windows are the staged dances
    through ``limit_dynamics`` (what ``choreo dance`` exports, less the ramps); L_sim's dances are not."""
    from choreo.motion.safety import SafetyLimits, limit_dynamics

    cfg = _tiny_config(pretrain_epochs=1, epochs=1, base_fractions=(0.5,), judge_as_exported=True)
    trainer = Trainer(nao, [clip], tmp_path, cfg)
    plain = Trainer(nao, [clip], tmp_path / "plain", _tiny_config(pretrain_epochs=1, epochs=1, base_fractions=(0.5,)))
    trainer.G.load_state_dict(plain.G.state_dict())
    with torch.no_grad():
        outs, stab_outs, dances = trainer.generate_for_training()
        plain_outs, _, plain_dances = plain.generate_for_training()
    trainer.close()
    plain.close()
    staged = plain_dances[0]
    bound = SafetyLimits.for_robot(nao).velocity * (1 + 1e-9)
    assert (np.abs(np.diff(staged, axis=0)) * 100 > bound).any()  # the clip's dance is faster than the bounds
    assert np.array_equal(dances[0], limit_dynamics(nao, staged))
    assert (np.abs(np.diff(dances[0], axis=0)) * 100 <= bound + 1e-9).all()
    assert np.allclose(stab_outs[0].numpy(), dances[0], atol=1e-5)  # D's windows are cut from these
    assert torch.equal(outs[0], plain_outs[0])  # L_sim: G's dance through the stages, not the limits


def test_a_training_songs_tail_is_its_music_after_the_dance(nao, clip, tmp_path):
    """``stability_tail_s``: the clip's own song from 1 s after the clip's last frame, 3 s of it, is
    a stability song (the music of the training genre that G does not imitate); where the song's file
    is not known there is none."""
    from dataclasses import replace

    from choreo.music.features import features_for_file
    from choreo.training.tensors import song_tail, stability_songs

    assert clip.audio_path is not None and clip.start_s > 20.0  # the crop from 20 s into the dance
    cfg = _tiny_config(base_fractions=(0.5,), stability_tail_s=3.0, d_warmup_epochs=0)
    (tail,) = stability_songs([clip], cfg)
    first = int(round(clip.start_s * 100)) + clip.frames + 100
    np.testing.assert_array_equal(tail, features_for_file(clip.audio_path).values[first:first + 300])
    song = features_for_file(clip.audio_path).values
    dance_first = int(round(clip.start_s * 100))
    np.testing.assert_array_equal(clip.features, song[dance_first:dance_first + clip.frames])  # the same time base
    assert song_tail(replace(clip, audio_path=None), 3.0) is None
    trainer = Trainer(nao, [clip], tmp_path, cfg)
    (stab,) = trainer.data.stability_features
    trainer.close()
    assert stab.shape[1:] == (300, 18)
    with pytest.raises(ValueError, match="exclude"):
        stability_songs([clip], _tiny_config(stability_tail_s=3.0, human_variant_share=0.5))


def test_stability_music_is_other_music_danced_but_not_imitated(nao, clip, tmp_path):
    """``stability_music``: a song with no dancer (the demo song), its first ``stability_music_s``,
    is danced by G and simulated beside the training dance, and counts for the stable flag."""
    from choreo.music.features import features_for_file

    demo = Path(__file__).resolve().parents[1] / "examples" / "demo.ogg"
    cfg = _tiny_config(pretrain_epochs=2, epochs=2, windows_per_epoch=8, base_fractions=(0.5,),
                       stability_music=(str(demo),), stability_music_s=3.0, d_warmup_epochs=0)
    trainer = Trainer(nao, [clip], tmp_path, cfg)
    (song,) = trainer.data.stability_features
    assert song.shape[1:] == (300, 18)
    np.testing.assert_array_equal(song[0].cpu().numpy(), features_for_file(demo).values[:300])
    for _ in range(2):
        trainer.pretrain_epoch()
    record = trainer.adversarial_epoch()
    trainer.close()
    assert len(trainer.progress.last_falls) == 2 and len(record["completion"]) == 1
    assert record["stable"] == all(f is None for f in trainer.progress.last_falls)
    with pytest.raises(ValueError, match="exclude"):
        Trainer(nao, [clip], tmp_path / "both", _tiny_config(stability_music=(str(demo),), human_variant_share=0.5))


def test_leg_targets_low_passed_by_gs_own_filter(nao, clip, tmp_path):
    """With ``leg_target_smoothing`` L_sim's leg targets are p^H through G's leg filter (the arms
    and head are p^H itself), while the logged MSE stays the MSE to p^H."""
    cfg = _tiny_config(pretrain_epochs=2, epochs=0, base_fractions=(0.5,), leg_smoothing_s=0.1,
                       leg_target_smoothing=True)
    trainer = Trainer(nao, [clip], tmp_path, cfg)
    legs = leg_mask(nao)
    raw = clip.angles
    target = trainer.data.similarity_targets[0].numpy().astype(np.float64)
    np.testing.assert_array_equal(target[:, ~legs], raw[:, ~legs].astype(np.float32))
    kernel = gaussian_kernel(10.0)
    half = kernel.size // 2
    padded = np.pad(raw[:, legs], ((half, half), (0, 0)), mode="edge")
    expected = np.stack([np.convolve(padded[:, j], kernel, mode="valid") for j in range(padded.shape[1])], axis=1)
    np.testing.assert_allclose(target[:, legs], expected, atol=2e-5)
    assert np.abs(target[:, legs] - raw[:, legs]).max() > 0.01  # the filter did something
    with torch.no_grad():
        out = trainer.generate_all()[0].numpy().astype(np.float64)
    record = trainer.pretrain_epoch()  # logs the MSE of the dance it started from
    trainer.close()
    assert record["mse"] == pytest.approx(np.mean((out - raw) ** 2), rel=1e-4)
    assert abs(np.mean((out - target) ** 2) - record["mse"]) > 1e-4 * record["mse"]
    plain = Trainer(nao, [clip], tmp_path / "plain", _tiny_config(pretrain_epochs=1, epochs=0, base_fractions=(0.5,)))
    plain.close()
    assert plain.data.similarity_targets is plain.data.targets


@pytest.mark.parametrize("yields", [True, False])
def test_the_gate_takes_no_lsim_step_while_dances_fall(nao, clip, tmp_path, yields):
    """With the stability term switched off (omega 0), an epoch whose dance falls leaves the gate
    exactly where it was when the gate yields; L_sim alone would move it."""
    cfg = _tiny_config(pretrain_epochs=2, epochs=1, windows_per_epoch=2, base_fractions=(0.5,), base_margin=0.0,
                       double_support=False, d_warmup_epochs=0, omega=0.0, epsilon=0.0, gate_yields_when_falling=yields)
    trainer = Trainer(nao, [clip], tmp_path, cfg)
    for _ in range(cfg.pretrain_epochs):
        trainer.pretrain_epoch()
    with torch.no_grad():  # legs near their upper limits: the robot topples
        trainer.G.head.bias[torch.from_numpy(leg_mask(nao))] = 3.0
    gate_before = [p.detach().clone() for p in (trainer.G.gate_head.weight, trainer.G.gate_head.bias)]
    head_before = trainer.G.head.weight.detach().clone()
    record = trainer.adversarial_epoch()
    trainer.close()
    assert not record["stable"]  # G-only's dance falls: the case under test
    assert not torch.equal(trainer.G.head.weight, head_before)  # the pose still learns from L_sim
    moved = [not torch.equal(p, q) for p, q in zip((trainer.G.gate_head.weight, trainer.G.gate_head.bias), gate_before)]
    assert moved == [not yields, not yields]


def test_a_fall_after_a_stable_epoch_rolls_g_back(nao, clip, tmp_path):
    """Stable epoch: G's state becomes the anchor. A fall next: G returns to exactly that state, its
    step scale halves and it takes no step; the anchor stands again and the scale grows by 1.2."""
    cfg = _tiny_config(pretrain_epochs=2, epochs=3, windows_per_epoch=2, base_fractions=(0.5,), base_margin=0.0,
                       double_support=False, d_warmup_epochs=0)
    trainer = Trainer(nao, [clip], tmp_path, cfg)
    for _ in range(cfg.pretrain_epochs):
        trainer.pretrain_epoch()
    anchor = {k: v.clone() for k, v in trainer.G.state_dict().items()}
    first = trainer.adversarial_epoch()
    assert first["stable"] and not first["rolled_back"]  # near the stand pose after 2 epochs: it stands
    with torch.no_grad():  # legs near their upper limits: the robot topples
        trainer.G.head.bias[torch.from_numpy(leg_mask(nao))] = 3.0
    second = trainer.adversarial_epoch()
    assert not second["stable"] and second["rolled_back"] and second["step_scale"] == pytest.approx(0.5)
    assert second["stability_boost"] == pytest.approx(2.0)  # the next step leans on D twice as hard
    for k, v in trainer.G.state_dict().items():
        assert torch.equal(v, anchor[k]), k
    third = trainer.adversarial_epoch()
    trainer.close()
    assert third["stable"] and third["step_scale"] == pytest.approx(0.6)
    assert third["stability_boost"] == pytest.approx(1.8)
    assert third["mse"] == pytest.approx(first["mse"])  # the same dance as the anchor's


def test_g_learning_rates_follow_the_gate_share_and_step_scale(nao, clip, tmp_path):
    cfg = _tiny_config(pretrain_epochs=1, epochs=0, base_fractions=(0.5,), base_margin=0.0, double_support=False)
    trainer = Trainer(nao, [clip], tmp_path, cfg)
    trainer.close()
    trainer._set_g_learning_rates()
    assert [g["lr"] for g in trainer.opt.g.param_groups] == pytest.approx([cfg.g_lr, cfg.gate_weight_lr,
                                                                          cfg.gate_bias_lr])
    trainer.progress.stable_epochs, trainer.progress.step_scale = 1, 0.5  # after a stable epoch and a rollback
    trainer._set_g_learning_rates()
    share = cfg.gate_lr_after_stable * 0.5
    assert [g["lr"] for g in trainer.opt.g.param_groups] == pytest.approx([cfg.g_lr * 0.5, cfg.gate_weight_lr * share,
                                                                          cfg.gate_bias_lr * share])


# --- resume ---------------------------------------------------------------------------------
class _Interrupt(Exception):
    pass


@pytest.mark.slow
def test_resume_after_interrupt_equals_straight_run(nao, clip, tmp_path):
    cfg = _tiny_config(pretrain_epochs=1, epochs=3, windows_per_epoch=3)
    straight = Trainer(nao, [clip], tmp_path / "straight", cfg)
    straight.run()

    def stop_after_two(record):
        if record["epoch"] == 2:
            raise _Interrupt  # like Ctrl-C between epochs: epoch 2 is saved, epoch 3 never starts

    first = Trainer(nao, [clip], tmp_path / "resumed", cfg)
    with pytest.raises(_Interrupt):
        first.run(stop_after_two)
    first.close()
    assert load_training_state(tmp_path / "resumed", nao)["adversarial_done"] == 1
    resumed = Trainer(nao, [clip], tmp_path / "resumed", resume=True)
    assert resumed.done_epochs == 2
    resumed.run()
    for a, b in ((straight.G, resumed.G), (straight.D, resumed.D)):
        for (k, v), w in zip(a.state_dict().items(), b.state_dict().values()):
            assert torch.equal(v, w), k
    assert [h["mse"] for h in straight.progress.history] == [h["mse"] for h in resumed.progress.history]
    np.testing.assert_array_equal(straight.buffer.angles, resumed.buffer.angles)
    np.testing.assert_array_equal(straight.buffer.fall, resumed.buffer.fall)


def test_pretraining_lr_decays_on_a_half_cosine():
    cfg = TrainConfig(pretrain_epochs=5, pretrain_lr=1e-2, pretrain_lr_end=0.1)
    rates = [cfg.pretrain_lr_at(e) for e in range(5)]
    assert rates[0] == pytest.approx(1e-2) and rates[-1] == pytest.approx(1e-3)
    assert rates[2] == pytest.approx(0.5 * (1e-2 + 1e-3))  # half way down at the middle epoch
    assert all(a > b for a, b in zip(rates, rates[1:]))
    old = TrainConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "pretrain_lr_end"})
    assert old.pretrain_lr_at(4) == pytest.approx(1e-2)  # a state saved before the decay keeps a constant rate
    older = TrainConfig.from_dict({k: v for k, v in cfg.to_dict().items()
                                   if k not in ("gate_yields_when_falling", "fall_rollback")})
    assert not older.gate_yields_when_falling and not older.fall_rollback  # and resumes as it was trained
    unfiltered = TrainConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "leg_smoothing_s"})
    assert unfiltered.leg_smoothing_s == 0
    faded = TrainConfig(fade_in_s=2.0, leg_filter_after_clip=True)
    assert TrainConfig.from_dict(faded.to_dict()) == faded
    unfaded = TrainConfig.from_dict({k: v for k, v in faded.to_dict().items()
                                     if k not in ("fade_in_s", "leg_filter_after_clip")})
    assert unfaded.fade_in_s == 0 and not unfaded.leg_filter_after_clip  # states saved before these existed
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def test_replay_buffer_round_trip():
    buf = ReplayBuffer(4, 3, 2)
    for k in range(3):
        buf.add(np.full((2, 3, 2), k, np.float32), np.array([3, 2]), np.array([1, 3]))
    assert len(buf) == 4 and buf.cursor == 2
    again = ReplayBuffer.from_state(buf.state())
    np.testing.assert_array_equal(again.angles, buf.angles)
    x, y, m = again.batch(np.array([0, 1]))
    assert y.tolist() == [[0, 1, 1], [0, 0, 0]] and m.tolist() == [[1, 1, 1], [1, 1, 0]]
    assert again.features_of(np.array([0, 1])) is None  # a buffer without features


def test_replay_buffer_keeps_each_windows_features():
    buf = ReplayBuffer(4, 3, 2, features=5)
    for k in range(3):
        buf.add(np.full((2, 3, 2), k, np.float32), np.array([3, 2]), np.array([1, 3]),
                np.full((2, 3, 5), 10 + k, np.float32))
    with pytest.raises(ValueError, match="5 features"):
        buf.add(np.zeros((1, 3, 2), np.float32), np.array([3]), np.array([3]))
    again = ReplayBuffer.from_state(buf.state())
    feats = again.features_of(np.array([0, 1, 2, 3]))
    assert feats.shape == (4, 3, 5) and feats[:, 0, 0].tolist() == [12, 12, 11, 11]  # the ring overwrote 0 and 1
    old = {k: v for k, v in buf.state().items() if k != "features"}  # saved before features existed
    assert ReplayBuffer.from_state(old).features_of(np.array([0])) is None


# --- metrics --------------------------------------------------------------------------------
def test_metrics():
    fps = 100
    t = np.arange(0, 10, 1 / fps)
    beats = np.arange(0.5, 9.6, 0.5)
    # speed minima of |sin| motion every 0.5 s, at the beats
    dance = np.stack([np.cos(2 * np.pi * t), 0.5 * np.cos(2 * np.pi * t)], axis=1)
    assert metrics.beat_alignment_score(dance, beats) > 0.9
    assert metrics.beat_alignment_score(dance, beats + 0.2) < 0.1
    assert np.isnan(metrics.beat_alignment_score(dance, np.array([20.0])))
    assert metrics.motion_ratio(0.5 * dance, dance) == pytest.approx(0.5)
    legs = np.array([True, False])
    damped = dance * np.array([0.25, 1.0])  # the "legs" at a quarter, the rest as the human moves
    parts = metrics.motion_parts([damped, dance[:500]], [dance, dance], legs)  # the second cut to 500 frames
    assert parts["legs"] == pytest.approx((0.25 + 1.0) / 2) and parts["rest"] == pytest.approx(1.0)
    assert parts["all"] == pytest.approx((metrics.motion_ratio(damped, dance) + 1.0) / 2)
    assert np.isnan(metrics.motion_parts([dance], [dance], np.array([True, True]))["rest"])
    assert metrics.mse(dance, dance + 0.1) == pytest.approx(0.01)
    assert metrics.completion_ratio(None, 10.0) == 1.0 and metrics.completion_ratio(2.5, 10.0) == 0.25


def test_paper_mode_trains_g_and_d_alone(nao, clip, tmp_path):
    """``--stages none``: G without the gate, no stage after it, no base pose searched; the
    checkpoint's dances are G's own angles."""
    config = TrainConfig.paper(**_TINY)
    assert config.is_paper and not TrainConfig().is_paper
    trainer = Trainer(nao, [clip], tmp_path / "paper", config)
    assert trainer.G.gate_head is None and not trainer.stages.any and trainer.stabilizer is None
    np.testing.assert_array_equal(trainer.G.support.numpy(), np.eye(nao.dof))  # no support map either
    summary = trainer.run()
    assert summary["adversarial_epochs"] == config.epochs
    model = trainer.model_checkpoint()
    assert not model.stages.any
    g = model.generator("dancehat")
    np.testing.assert_allclose(generate(model, clip.features, robot=nao), generate_angles(g, clip.features))


def test_fall_windows_are_cut_from_the_whole_dance_around_its_fall():
    """:func:`fall_windows`: ``count`` windows of each dance that fell, none of one that stood, each
    the dance's own frames (no ramp from the stand pose) with the fall 0.3-0.9 of the length past the ramp."""
    from choreo.training.windows import build_windows, fall_windows

    rng = np.random.default_rng(0)
    picked, at = fall_windows(rng, [None, 500, 30], 3, ramp=50, length=200)
    assert [w.dance for w in picked] == [1, 1, 1, 2, 2, 2] and not any(w.ramp for w in picked)
    assert all(110 <= a < 230 for a in at[:3]) and all(w.start + a == 500 for w, a in zip(picked[:3], at[:3]))
    assert all(w.start == 0 and a == 30 for w, a in zip(picked[3:], at[3:]))  # a fall near the start
    dances = [torch.zeros(10, 2), torch.arange(2000.0).reshape(1000, 2), torch.ones(40, 2)]
    win, valid = build_windows(dances, picked, torch.full((2,), -1.0), 50, 200)
    for w, seq, n in zip(picked[:3], win[:3], valid[:3]):
        assert n == 250 and torch.equal(seq, dances[1][w.start:w.start + 250])
    assert list(valid[3:]) == [40, 40, 40]  # shorter than a window: padded, the valid frames counted


def test_a_paper_epoch_labels_its_fall_windows_by_the_whole_dances_rollout(nao, clip, tmp_path):
    """Paper mode (``fall_windows`` = 4): an epoch whose whole dance falls also puts 4 windows of
    that dance into D's buffer, labelled by the whole dance's rollout (its fall at the same frame),
    and they count in the held-out figures and in G's stability term."""
    from choreo.training.config import PAPER_FALL_WINDOWS

    config = TrainConfig.paper(**{**_TINY, "epochs": 1, "d_warmup_epochs": 0})
    assert config.fall_windows == PAPER_FALL_WINDOWS == 4 and TrainConfig().fall_windows == 0
    trainer = Trainer(nao, [clip], tmp_path / "paper", config)
    for _ in range(config.pretrain_epochs):
        trainer.pretrain_epoch()
    _, _, dances = trainer.generate_for_training()
    whole = trainer.simulator.play_angles(dances[0][None])[0]
    assert whole.fell  # G after 30 epochs of L_sim alone falls
    fall = int(np.argmax(whole.fallen))
    seen, loss_of = [], trainer._generator_loss
    trainer._generator_loss = lambda outs, windows, valid: (seen.append(len(windows)), loss_of(outs, windows, valid))[1]
    trainer.adversarial_epoch()
    trainer.close()
    assert seen == [config.windows_per_epoch + 4]  # G's stability term reads them too
    n = 2 * config.windows_per_epoch
    assert len(trainer.buffer) == n + 4 and trainer.progress.last_falls == [fall]
    for slot in range(n, n + 4):
        angles, first = trainer.buffer.angles[slot], int(trainer.buffer.fall[slot])
        start = fall - first
        assert 0 <= start and first < trainer.buffer.valid[slot]
        np.testing.assert_allclose(angles[:trainer.buffer.valid[slot]],
                                   dances[0][start:start + trainer.buffer.valid[slot]], atol=1e-6)


# --- CLI bad input -----------------------------------------------------------------------------
def test_cli_unknown_robot(tmp_path, capsys):
    assert cli_main(["train", "--robot", "no_such_robot", "--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.startswith("error:")
    assert cli_main(["evaluate", "--robot", "no_such_robot", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("error:")


def test_cli_empty_dataset(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli_main(["train", "--robot", "nao", "--data", str(empty), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "Traceback" not in err
    assert cli_main(["train", "--robot", "nao", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.startswith("error:")


def test_cli_checkpoint_for_another_robot(nao, tmp_path, capsys):
    trainer = Trainer(nao, [TrainingDance("x", np.zeros((300, 18), np.float32), np.tile(nao.stand_pose, (300, 1)))],
                      tmp_path / "nao_ckpt", _tiny_config())
    trainer.model_checkpoint().save(tmp_path / "nao_ckpt" / MODEL_FILE)
    code = cli_main(["evaluate", "--robot", "op2", "--checkpoint", str(tmp_path / "nao_ckpt"), str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error:") and "nao" in err
    # resuming someone else's training is refused too
    ckpt_state = tmp_path / "nao_ckpt"
    from choreo.model.checkpoint import save_torch_atomic

    save_torch_atomic(ckpt_state / STATE_FILE, trainer.training_state())
    code = cli_main(["train", "--robot", "op2", "--data", str(tmp_path), "--out", str(ckpt_state), "--resume"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error:")
    # and an existing training is not overwritten without --force
    code = cli_main(["train", "--robot", "nao", "--data", str(tmp_path), "--out", str(ckpt_state)])
    assert code == 2 and "--force" in capsys.readouterr().err


def test_trainer_simulates_and_imitates_the_balanced_dance(nao, clip, tmp_path):
    """With ``balance_filter`` the dances G is trained on (L_sim and the stability term) and the ones
    MuJoCo plays are G's output through the balance filter; the gradient reaches G as without it."""
    cfg = _tiny_config(pretrain_epochs=1, epochs=0, base_fractions=(0.5,), balance_filter=True, leg_limit_fit=True)
    trainer = Trainer(nao, [clip], tmp_path, cfg)
    assert trainer.stages.balance_filter and trainer.G.config.leg_limit_fit and trainer.stabilizer is not None
    outs, stab, judged = trainer.generate_for_training()
    with torch.no_grad():
        plain = trainer.G(trainer.data.features[0])[0]
    expected = trainer.stabilizer.apply(plain.numpy().astype(np.float64))
    # MuJoCo judges the very bits a dance of this G is generated as (not float32's rounding of G + shift)
    np.testing.assert_array_equal(judged[0], dance_angles(trainer.G, clip.features, trainer.stages, nao))
    assert np.abs(expected - plain.numpy()).max() > 1e-4  # the filter moved the legs
    np.testing.assert_allclose(outs[0].detach().numpy(), expected, atol=1e-5)
    np.testing.assert_allclose(stab[0].detach().numpy(), expected, atol=1e-5)
    weight = trainer.G.head.weight
    outs[0].pow(2).sum().backward()
    through_filter = weight.grad.clone()
    weight.grad = None
    shift = torch.from_numpy(expected).float() - plain  # the filter's correction as a constant
    (trainer.G(trainer.data.features[0])[0] + shift).pow(2).sum().backward()
    np.testing.assert_allclose(weight.grad.numpy(), through_filter.numpy(), rtol=1e-4, atol=1e-6)
    trainer.close()


def test_seeding_for_a_training_asks_for_deterministic_kernels_without_loading_the_compiler():
    """``seed_everything(seed, threads)`` turns torch's deterministic-algorithms flag on (warnings
    only) and leaves torch's compiler stack unloaded: importing it loads triton's native library,
    which crashed a test run under load (a fresh process, so nothing else has loaded it)."""
    import subprocess
    import sys

    code = ("import sys, torch; from choreo.runtime import seed_everything; seed_everything(3, threads=1); "
            "print(torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled(), "
            "torch.get_num_threads(), 'torch._inductor' in sys.modules, 'triton' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["True", "True", "1", "False", "False"]
