"""Where choreo keeps its files: the cache follows ``XDG_CACHE_HOME``; ``CHOREO_HOME`` and ``CHOREO_CACHE``
override it (the test run's isolation, tests/conftest.py, relies on them)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from choreo.paths import cache_dir, choreo_home, user_checkpoints_dir, user_robots_dir


def test_the_cache_follows_xdg_cache_home(monkeypatch, tmp_path):
    monkeypatch.delenv("CHOREO_HOME", raising=False)
    monkeypatch.delenv("CHOREO_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg-cache"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg-data"))
    assert cache_dir() == tmp_path / "xdg-cache" / "choreo"
    assert choreo_home() == tmp_path / "xdg-data" / "choreo"  # robots and checkpoints stay data
    assert not cache_dir().is_relative_to(choreo_home())


def test_without_xdg_cache_home_the_cache_is_in_dot_cache(monkeypatch, tmp_path):
    monkeypatch.delenv("CHOREO_HOME", raising=False)
    monkeypatch.delenv("CHOREO_CACHE", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cache_dir() == Path(tmp_path) / ".cache" / "choreo"


def test_choreo_home_moves_everything_the_cache_too(monkeypatch, tmp_path):
    monkeypatch.delenv("CHOREO_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg-cache"))
    monkeypatch.setenv("CHOREO_HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / "cache"
    assert user_robots_dir() == tmp_path / "home" / "robots"
    assert user_checkpoints_dir() == tmp_path / "home" / "checkpoints"


def test_choreo_cache_moves_the_cache_alone(monkeypatch, tmp_path):
    monkeypatch.setenv("CHOREO_HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg-cache"))
    monkeypatch.setenv("CHOREO_CACHE", str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"
    assert user_robots_dir() == tmp_path / "home" / "robots"


def test_the_features_cache_writes_under_xdg_cache_home(monkeypatch, tmp_path):
    """Analysing a song fills the features cache in ``$XDG_CACHE_HOME/choreo/features`` with its features."""
    import soundfile as sf
    from test_features import click_track

    from choreo.music.audio import ANALYSIS_SR
    from choreo.music.features import MusicFeatures, feature_cache_path, features_for_file

    monkeypatch.delenv("CHOREO_HOME", raising=False)
    monkeypatch.delenv("CHOREO_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg-cache"))
    song = tmp_path / "song.wav"
    sf.write(song, click_track(120, 2.0)[0], ANALYSIS_SR)
    features = features_for_file(song)
    folder = tmp_path / "xdg-cache" / "choreo" / "features"
    (entry,) = folder.iterdir()
    assert entry == feature_cache_path(song) and entry.stat().st_size > 0
    assert np.array_equal(MusicFeatures.load(entry).values, features.values)
    assert np.array_equal(features_for_file(song).values, features.values) and list(folder.iterdir()) == [entry]
