"""Headless OpenGL for MuJoCo's off-screen renderer: pick a working backend by itself.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is imported (``mujoco.rendering.classic.gl_context``),
and PyOpenGL fixes its platform when ``OpenGL`` is first imported. choreo imports ``mujoco`` long
before anything is rendered, so the backend is chosen like this:

1. ``$MUJOCO_GL`` set by the user wins (``egl``, ``osmesa``, ``glfw``, ...).
2. Otherwise each of :data:`BACKENDS` is tried in a fresh Python subprocess (a failed GL
   initialisation cannot be undone in-process), and the first that renders a frame is used.
3. The chosen backend is bound in this process by setting ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``)
   and reloading MuJoCo's ``gl_context`` module, which :class:`mujoco.Renderer` reads at construction.

Where nothing works, :class:`choreo.errors.RenderError` names the Debian packages to install.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import warnings

import mujoco
import numpy as np

from choreo.errors import RenderError

BACKENDS = ("egl", "osmesa")
"""Headless backends tried in this order."""
PACK_INVERT = True
"""Read rows top row first where the GL offers ``GL_MESA_pack_invert`` (False: always bottom-up)."""
GL_PACK_INVERT_MESA = 0x8758  # the pixel-store parameter of GL_MESA_pack_invert

SYSTEM_PACKAGES = {
    "egl": ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libopengl0"),
    "osmesa": ("libosmesa6",),
}
"""Debian/Ubuntu packages each backend needs (Mesa software rendering is enough; no GPU)."""

_INSTALL_HINT = (
    "install headless OpenGL ('apt-get install " + " ".join(SYSTEM_PACKAGES["egl"] + SYSTEM_PACKAGES["osmesa"]) + "')"
)

_PROBE = """
import mujoco
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom type="sphere" size="0.1"/></worldbody></mujoco>')
r = mujoco.Renderer(m, 16, 16)
r.update_scene(mujoco.MjData(m))
r.render()
r.close()
print("ok")
"""

_chosen: str | None = None
_user_backend: str | None = None
_probe_errors: dict[str, str] = {}


_USER_LP_THREADS = "LP_NUM_THREADS" in os.environ
"""Whether the user chose llvmpipe's thread count (then choreo leaves it alone)."""


def probe(backend: str, timeout_s: float = 60.0) -> str | None:
    """Try ``backend`` in a fresh interpreter. Returns ``None`` if it renders, else the last error line."""
    env = {**os.environ, "MUJOCO_GL": backend}
    env.pop("PYOPENGL_PLATFORM", None)
    if backend in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = backend
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                              timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout_s:.0f} s"
    if proc.returncode == 0 and proc.stdout.strip().endswith("ok"):
        return None
    lines = [ln.strip() for ln in proc.stderr.splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit status {proc.returncode}"


def select_backend() -> str:
    """The GL backend to render with (``$MUJOCO_GL`` if set, else the first of :data:`BACKENDS` that works)."""
    global _chosen, _user_backend
    if _chosen is not None:
        return _chosen
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    if requested:
        _chosen = _user_backend = requested
        return requested
    for backend in BACKENDS:
        error = probe(backend)
        if error is None:
            _chosen = backend
            return backend
        _probe_errors[backend] = error
    tried = "; ".join(f"{b}: {e}" for b, e in _probe_errors.items())
    raise RenderError(f"no headless OpenGL backend works here ({tried}); {_INSTALL_HINT}, "
                      "or set MUJOCO_GL to a backend that works here")


def _failure(backend: str, message: str) -> str:
    """The one-line error for a backend that does not render."""
    if _chosen_by_user():
        return (f"off-screen rendering with MUJOCO_GL={backend} failed ({message}); unset MUJOCO_GL to let choreo "
                f"pick a headless backend ({', '.join(BACKENDS)}), or {_INSTALL_HINT}")
    return f"off-screen rendering with MUJOCO_GL={backend} failed ({message}); {_INSTALL_HINT}"


def _chosen_by_user() -> bool:
    return _user_backend is not None


def rasterizer_threads(core_share: float = 1.0, cores: int | None = None) -> int:
    """Threads for Mesa's llvmpipe rasterizer: ``core_share`` of the cores, at least 1."""
    if cores is None:
        cores = os.cpu_count() or 1
    return max(1, int(cores * core_share))


def set_rasterizer_threads(threads: int) -> None:
    """Set ``LP_NUM_THREADS`` for the GL contexts made from now on, unless the user set it.

    Mesa reads it when a process makes its first GL context; hardware drivers ignore it.
    """
    if not _USER_LP_THREADS:
        os.environ["LP_NUM_THREADS"] = str(int(threads))


def activate(backend: str) -> None:
    """Make :class:`mujoco.Renderer` use ``backend`` in this process."""
    from mujoco.rendering.classic import gl_context

    platform = os.environ.get("PYOPENGL_PLATFORM")
    if backend in ("egl", "osmesa"):
        if "OpenGL" in sys.modules and platform not in (None, backend):
            raise RenderError(
                f"PyOpenGL was already set up for {platform!r} in this process, so MUJOCO_GL={backend} cannot be "
                f"used; set MUJOCO_GL={platform} or start a new process"
            )
        os.environ["PYOPENGL_PLATFORM"] = backend
    os.environ["MUJOCO_GL"] = backend
    if getattr(gl_context, "_MUJOCO_GL", None) != backend:
        try:
            importlib.reload(gl_context)
        except Exception as exc:  # MuJoCo raises RuntimeError for an invalid MUJOCO_GL
            raise RenderError(_failure(backend, " ".join(str(exc).split()))) from None


class OffscreenRenderer:
    """Renders ``model``'s scene off-screen into ``width`` x ``height`` RGB (or RGBA) buffers.

    A thin layer over MuJoCo's documented rendering calls (``mjv_updateScene``, ``mjr_render``,
    ``mjr_readPixels``). Where the GL has Mesa's ``GL_MESA_pack_invert`` (Mesa's software
    renderers do) the rows are read top row first at no cost (:attr:`top_down`); elsewhere they
    stay in OpenGL's bottom-up order, which ffmpeg's ``vflip`` undoes more cheaply than a copy.
    ``channels="rgba"`` reads the framebuffer's own four channels with ``glReadPixels``: a copy,
    about 0.3 ms at 1280x720 on llvmpipe, where packing to RGB takes 0.8-1.4 ms (docs/performance.md).
    Close it (or use it as a context manager) when done.
    """

    CHANNELS = {"rgb": 3, "rgba": 4}
    """Channel orders :meth:`render` writes, and their channel counts."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, max_geom: int = 10000) -> None:
        self.model, self.width, self.height = model, int(width), int(height)
        self.backend = select_backend()
        activate(self.backend)
        from mujoco.rendering.classic import gl_context

        self._gl = None
        self._context = None
        try:
            with warnings.catch_warnings(record=True) as caught:  # GLFW reports a missing display as warnings
                warnings.simplefilter("always")
                self._gl = gl_context.GLContext(self.width, self.height)
                self._gl.make_current()
                self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
                mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        except Exception as exc:
            self.close()
            message = " ".join(str(w.message) for w in caught[:1]) or " ".join(str(exc).split())
            raise RenderError(_failure(self.backend, message)) from None
        if self._context.currentBuffer != mujoco.mjtFramebuffer.mjFB_OFFSCREEN:
            self.close()
            raise RenderError(_failure(self.backend, "no off-screen framebuffer"))
        self.top_down = PACK_INVERT and _has_extension("GL_MESA_pack_invert")
        """True: :meth:`render` gives the top row first; False: the bottom row first."""
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self.option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)

    def render(self, data: mujoco.MjData, camera: mujoco.MjvCamera, out: np.ndarray,
               channels: str = "rgb") -> np.ndarray:
        """Draw ``data`` seen by ``camera`` into ``out`` (height, width, 3 or 4) uint8, top row first if
        :attr:`top_down` (else bottom row first), with the colour channels in ``channels`` order
        ("rgb", or "rgba": the framebuffer's alpha as it is, which the encoder ignores)."""
        if self._context is None:
            raise RenderError("the renderer is closed")
        if channels not in self.CHANNELS:
            raise RenderError(f"unknown channel order {channels!r}; use 'rgb' or 'rgba'")
        shape = (self.height, self.width, self.CHANNELS[channels])
        if out.shape != shape or out.dtype != np.uint8 or not out.flags.c_contiguous:
            raise RenderError(f"render buffer must be C-contiguous {shape} uint8")
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, data, self.option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        mujoco.mjr_render(self._rect, self.scene, self._context)
        if self.top_down:
            from OpenGL import GL

            GL.glPixelStorei(GL_PACK_INVERT_MESA, GL.GL_TRUE)  # before each read: cheap, and never stale
        if channels == "rgb":
            mujoco.mjr_readPixels(out, None, self._rect, self._context)
        else:
            self._read_rgba(out)
        return out

    def _read_rgba(self, out: np.ndarray) -> None:
        """``mjr_readPixels`` with GL_RGBA: resolve the multisampled buffer if any, read, rebind."""
        from OpenGL import GL  # imported after the context exists: PyOpenGL's platform is set by then

        ctx = self._context
        source = ctx.offFBO
        if ctx.offSamples:
            GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, ctx.offFBO)
            GL.glBindFramebuffer(GL.GL_DRAW_FRAMEBUFFER, ctx.offFBO_r)
            GL.glBlitFramebuffer(0, 0, self.width, self.height, 0, 0, self.width, self.height,
                                 GL.GL_COLOR_BUFFER_BIT, GL.GL_NEAREST)
            source = ctx.offFBO_r
        GL.glBindFramebuffer(GL.GL_READ_FRAMEBUFFER, source)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
        GL.glReadPixels(0, 0, self.width, self.height, GL.GL_RGBA, GL.GL_UNSIGNED_BYTE, out)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, ctx)

    def close(self) -> None:
        if self._context is not None:
            if self._gl is not None:
                self._gl.make_current()
            self._context.free()
            self._context = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _has_extension(name: str) -> bool:
    """Whether the current GL context lists the extension ``name``."""
    from OpenGL import GL

    try:
        count = int(GL.glGetIntegerv(GL.GL_NUM_EXTENSIONS))
        return any(GL.glGetStringi(GL.GL_EXTENSIONS, i).decode() == name for i in range(count))
    except Exception:  # a GL without glGetStringi (before 3.0): the one-string list
        return name in (GL.glGetString(GL.GL_EXTENSIONS) or b"").decode().split()


def system_packages() -> list[str]:
    """Every Debian package of :data:`SYSTEM_PACKAGES`, in order."""
    return [p for backend in BACKENDS for p in SYSTEM_PACKAGES[backend]]
