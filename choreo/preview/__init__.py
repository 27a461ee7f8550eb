"""Previews: headless MuJoCo renders of a robot dancing, as MP4 (with the song) or PNG."""

from __future__ import annotations

from typing import Any

__all__ = ["PreviewOptions", "PreviewResult", "render_still", "render_stills", "render_video"]


def __getattr__(name: str) -> Any:
    # Rendering pulls in MuJoCo, GL and the exporters: load it only when used, so that the CLI
    # (which reads the camera and quality names from this package) starts quickly.
    if name in __all__:
        from choreo.preview import render

        return getattr(render, name)
    raise AttributeError(f"module 'choreo.preview' has no attribute {name!r}")
