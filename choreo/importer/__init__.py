"""``choreo add-robot``: a URDF or MJCF description to a robot folder (``robot.toml`` + MJCF)."""

DEFAULT_CONTROL_PERIOD_S = 0.01
"""The command cycle (s) of an imported robot when ``--control-period`` does not give its own."""
