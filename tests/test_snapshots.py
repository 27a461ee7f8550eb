"""Resuming a rollout from the snapshots of an earlier one (choreo.motion.snapshots), on the tiny biped."""

import numpy as np
import pytest

from choreo.motion.simulation import Simulator
from choreo.motion.snapshots import Snapshots, chunk_digest
from choreo.motion.trajectory import Trajectory


def _sway(robot, seconds: float, snap_at_s: float | None = None) -> Trajectory:
    """A slow hip sway that stands; with ``snap_at_s`` the hips snap forward then (a fall)."""
    t = np.arange(int(seconds * 100) + 1) / 100.0
    angles = np.zeros((len(t), 3))
    angles[:, 1:] = 0.05 * np.sin(2 * np.pi * 0.5 * t)[:, None]
    if snap_at_s is not None:
        angles[t >= snap_at_s, 1:] = 1.4
    return Trajectory.from_fps(robot.joint_names, angles)


def test_a_dance_changed_late_plays_from_the_shared_chunks_as_a_fresh_play_would(tiny_robot):
    base, changed = _sway(tiny_robot, 6.0), _sway(tiny_robot, 6.0, snap_at_s=4.2)
    with Simulator(tiny_robot, nthread=1) as sim:
        first = sim.play_many([base], keep=True)[0]
        fresh = sim.play_many([changed], keep=True)[0]
        resumed = sim.play_many([changed], resume=[[first.snapshots]], keep=True)[0]
    assert not first.fell and len(first.snapshots.states) == 7  # the floor and after each of 6 chunks
    assert fresh.fell and 4.2 < fresh.fall_time_s < 5.0
    assert (resumed.fall_time_s, resumed.fall_reason) == (fresh.fall_time_s, fresh.fall_reason)
    assert len(resumed.snapshots.states) == len(fresh.snapshots.states) == 5  # none after the chunk it fell in
    for a, b in zip(resumed.snapshots.states, fresh.snapshots.states):
        assert np.array_equal(a, b)  # bit for bit: the chunks after the resume too
    assert resumed.snapshots.digests[:4] == first.snapshots.digests[:4]
    assert resumed.snapshots.digests[4] != first.snapshots.digests[4]


def test_the_resume_starts_from_the_kept_state_of_the_last_chunk_the_controls_share(tiny_robot):
    base, changed = _sway(tiny_robot, 6.0), _sway(tiny_robot, 6.0, snap_at_s=4.2)
    with Simulator(tiny_robot, nthread=1) as sim:
        kept = sim.play_many([base], keep=True)[0].snapshots
        lying = [s.copy() for s in kept.states]
        for s in lying[1:]:
            s[3] = 0.0  # the torso on the floor in every kept state after the start (state = [time, qpos, ...])
        tampered = Snapshots(kept.scene, kept.chunk_ticks, lying, list(kept.digests))
        resumed = sim.play_many([changed], resume=[[tampered]])[0]
        differs_at_once = _sway(tiny_robot, 6.0, snap_at_s=0.5)
        fresh_start = sim.play_many([differs_at_once], resume=[[tampered]])[0]
        alone = sim.play_many([differs_at_once])[0]
    # chunks 0-3 share their controls, chunk 4 (4-5 s) holds the snap: resumed at 4 s, from the state kept there
    assert resumed.fell and resumed.fall_time_s == pytest.approx(4.0 + sim.timestep)
    assert fresh_start.fall_time_s == alone.fall_time_s  # its first chunk differs: played from the floor


def test_snapshots_match_only_on_their_scene_and_start(tiny_robot):
    with Simulator(tiny_robot, nthread=1) as sim:
        kept = sim.play_many([_sway(tiny_robot, 3.0)], keep=True)[0].snapshots
    digests = list(kept.digests)
    same = kept.matching_chunks(kept.scene, kept.chunk_ticks, kept.states[0], lambda k: digests[k])
    assert same == 3
    other_start = kept.states[0].copy()
    other_start[1] += 1e-9
    assert kept.matching_chunks(kept.scene, kept.chunk_ticks, other_start, lambda k: digests[k]) == 0
    assert kept.matching_chunks(kept.scene, kept.chunk_ticks, kept.states[0], lambda k: None) == 0
    one_bit = np.zeros((2, 3))
    one_bit[1, 2] = 5e-324  # the smallest subnormal: one bit set
    assert chunk_digest(one_bit) != chunk_digest(np.zeros((2, 3))) == chunk_digest(np.zeros((2, 3)))


def test_a_batch_stopped_at_its_first_fall_still_finds_the_earliest_when_some_rollouts_resumed_ahead(tiny_robot):
    base, late_fall = _sway(tiny_robot, 6.0), _sway(tiny_robot, 6.0, snap_at_s=4.2)
    early_fall = _sway(tiny_robot, 6.0, snap_at_s=1.5)
    early_fall = Trajectory(early_fall.joint_names, early_fall.times, early_fall.angles + 1e-3)  # differs from 0 s on
    with Simulator(tiny_robot, nthread=1) as sim:
        kept = sim.play_many([base], keep=True)[0].snapshots
        late, early = sim.play_many([late_fall, early_fall], resume=[[kept], [kept]], stop_batch_at_fall=True)
        alone = sim.play_many([early_fall])[0]
    assert late.fell and late.fall_time_s > 4.2  # resumed at 4 s: it falls in the batch's first chunk
    assert early.fell and early.fall_time_s == alone.fall_time_s  # played from the floor to its own, earlier fall


def test_a_rollout_resumed_past_the_time_it_is_played_until_stood_until_then(tiny_robot):
    base, late_fall = _sway(tiny_robot, 6.0), _sway(tiny_robot, 6.0, snap_at_s=4.2)
    with Simulator(tiny_robot, nthread=1) as sim:
        kept = sim.play_many([base], keep=True)[0].snapshots
        cut = sim.play_many([late_fall], resume=[[kept]], until_s=2.5)[0]
        again = sim.play_many([base], resume=[[kept]])[0]
    assert not cut.fell and cut.simulated_s >= 2.5  # its first 4 chunks are the base's, which stood
    assert not again.fell and again.simulated_s == pytest.approx(6.0)  # the same dance: nothing left to play


def test_a_batch_stopped_at_its_first_fall_stops_once_the_rollouts_behind_it_pass_it(tiny_robot):
    base, late_fall = _sway(tiny_robot, 6.0), _sway(tiny_robot, 6.0, snap_at_s=4.2)
    standing = _sway(tiny_robot, 10.0)
    standing = Trajectory(standing.joint_names, standing.times, standing.angles + 1e-3)  # played from the floor
    with Simulator(tiny_robot, nthread=1) as sim:
        kept = sim.play_many([base], keep=True)[0].snapshots
        late, stood = sim.play_many([late_fall, standing], resume=[[kept], []], stop_batch_at_fall=True)
    assert late.fell and not stood.fell
    assert late.fall_time_s <= stood.simulated_s < late.fall_time_s + 1.0 + 1e-9  # cut a chunk past the fall
