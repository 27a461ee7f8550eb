"""Previews: headless MuJoCo renders of a robot dancing, as MP4 (with the song) or PNG."""

from choreo.preview.render import PreviewOptions, PreviewResult, render_still, render_video

__all__ = ["PreviewOptions", "PreviewResult", "render_still", "render_video"]
