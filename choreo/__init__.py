"""choreo: turn a song into a dance a humanoid robot performs without falling.

The path a song takes: :mod:`choreo.audio` -> :mod:`choreo.features` -> :mod:`choreo.generator`
-> :mod:`choreo.trajectory` -> :mod:`choreo.safety` -> :mod:`choreo.simulation` ->
:mod:`choreo.export` (-> :mod:`choreo.preview`). Robots live in :mod:`choreo.robot`.
"""

__version__ = "0.1.0"
