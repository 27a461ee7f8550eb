"""The music analysed in a child process while ``choreo dance`` loads its model (choreo.music.prefetch)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import soundfile as sf
from test_features import song

import choreo.music.prefetch as prefetch
from choreo.errors import AudioError
from choreo.music.features import features_for_file
from choreo.music.prefetch import FeaturePrefetch, can_fork


@pytest.fixture
def needs_fork():
    if not can_fork():  # checked when the test runs: an earlier test may have left a thread running
        pytest.skip("no fork here, or other threads running")


@pytest.fixture
def wav(tmp_path, monkeypatch):
    monkeypatch.setenv("CHOREO_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "song.wav"
    sf.write(path, song(4.0), 44_100)
    return path


@pytest.mark.usefixtures("needs_fork")
def test_the_child_analyses_the_song_the_same_way(wav, monkeypatch):
    with FeaturePrefetch(wav, cache=False) as music:
        assert music.running
        # from here on the parent cannot analyse: what comes back is the child's work
        monkeypatch.setattr(prefetch, "features_for_file", lambda *a, **k: pytest.fail("analysed in the parent"))
        features = music.result()
        assert not music.running
    expected = features_for_file(wav, cache=False)
    np.testing.assert_array_equal(features.values, expected.values)
    np.testing.assert_array_equal(features.beat_times, expected.beat_times)
    assert features.tempo_bpm == expected.tempo_bpm and features.duration_s == expected.duration_s


@pytest.mark.usefixtures("needs_fork")
def test_a_bad_song_raises_the_analysis_own_error_in_the_parent(tmp_path):
    text = tmp_path / "notes.mp3"
    text.write_text("these are not the samples of a song\n" * 50)
    with pytest.raises(AudioError) as direct:
        features_for_file(text, cache=False)
    with FeaturePrefetch(text, cache=False) as music:
        assert music.running
        with pytest.raises(AudioError) as prefetched:
            music.result()
    assert str(prefetched.value) == str(direct.value)


def test_no_child_while_other_threads_run(wav):
    release = threading.Event()
    other = threading.Thread(target=release.wait, daemon=True)
    other.start()
    try:
        assert not can_fork()
        with FeaturePrefetch(wav) as music:
            assert not music.running
            features = music.result()
    finally:
        release.set()
        other.join()
    assert features.frames == 401 and features.tempo_bpm == pytest.approx(120.0, rel=0.02)


@pytest.mark.usefixtures("needs_fork")
def test_leaving_the_block_stops_the_child(wav):
    with FeaturePrefetch(wav, cache=False) as music:
        process = music._process
        assert process is not None and process.is_alive()
    assert not music.running
    with pytest.raises(ValueError):  # joined and closed: nothing is left running
        process.is_alive()
