"""Finding a screen for a pygame window, and refusing one that would never be seen.

SDL falls back to drawing off-screen when it finds no display, and a window there opens
nowhere and waits for keys for ever. :func:`require_display` looks at the environment,
:func:`init_display` starts pygame's display and refuses that fallback, both with a one-line
``RuntimeError`` naming what was tried; :func:`import_pygame` imports pygame lazily, with an
install hint. :mod:`qavoid.render` draws; this module only decides whether a window can open.
"""
import contextlib
import os
import sys
import threading

#: SDL's video drivers that draw to no screen: a window there is never seen and gets no keys
HEADLESS_DRIVERS = ("dummy", "offscreen")


def _display_tried():
    """What SDL was given to find a screen, e.g. "DISPLAY=:97 (X11), WAYLAND_DISPLAY=wayland-0"."""
    parts = [f"SDL_VIDEODRIVER={os.environ['SDL_VIDEODRIVER']}"] if os.environ.get("SDL_VIDEODRIVER") else []
    parts += [f"{name}={os.environ[name]} ({kind})" for name, kind in (("DISPLAY", "X11"), ("WAYLAND_DISPLAY", "Wayland"))
              if os.environ.get(name)]
    return ", ".join(parts) or "no DISPLAY, WAYLAND_DISPLAY or SDL_VIDEODRIVER"


def require_display(screen=False):
    """Raise ``RuntimeError`` (a one-line message) when no window can be shown.

    With no ``SDL_VIDEODRIVER`` chosen, SDL falls back to its "offscreen" driver when there is
    no screen, and a window would be drawn to nowhere without a word; so on Linux a window
    needs ``DISPLAY`` (X11) or ``WAYLAND_DISPLAY``. A driver chosen by hand (``dummy`` in tests,
    ``x11``, ...) is trusted, unless ``screen=True``: a window that a person must see or type
    into (``qavoid play``, ``watch``, ``render --window``) refuses the drivers that draw to no
    screen (:data:`HEADLESS_DRIVERS`) even when chosen. This looks at the environment only;
    :func:`init_display` also refuses SDL's silent fallback when the variables name a display
    that does not answer.
    """
    chosen = os.environ.get("SDL_VIDEODRIVER", "")
    if chosen:
        if screen and chosen.lower() in HEADLESS_DRIVERS:
            raise RuntimeError(f"SDL_VIDEODRIVER={chosen} draws to no screen, so the window would never be seen: "
                               "unset SDL_VIDEODRIVER on a desktop, or write a GIF instead (--record PATH, --gif PATH)")
        return
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RuntimeError("no display to open a window on (DISPLAY and WAYLAND_DISPLAY are unset): "
                           "write a GIF instead (qavoid render MODEL --gif PATH), or run on a desktop "
                           "or under Xvfb")


@contextlib.contextmanager
def _quiet_stderr():
    """Hold back what SDL's drivers print to the process's stderr while they probe (for example
    Wayland's "XDG_RUNTIME_DIR is invalid"), so a refusal stays one line."""
    sys.stderr.flush()
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to protect (closed): nothing to hold back
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def init_display(pg, screen=False):
    """``pg.display.init()``, refusing (``RuntimeError``, one line) a display that cannot show a window.

    SDL tries X11 and Wayland in turn and, when neither answers (``DISPLAY=:97`` with no X
    server behind it, a stale ``WAYLAND_DISPLAY``), falls back to its off-screen driver: the
    window would open nowhere and wait for keys for ever. That fallback is refused here, naming
    what was tried; a headless driver chosen by hand is refused too with ``screen=True``
    (see :func:`require_display`).
    """
    require_display(screen)
    try:
        with _quiet_stderr():
            pg.display.init()
    except pg.error as exc:
        raise RuntimeError(f"no window can open: SDL could not start a display ({exc}) with {_display_tried()}") from None
    driver = pg.display.get_driver()
    chosen = os.environ.get("SDL_VIDEODRIVER", "").lower()
    if driver in HEADLESS_DRIVERS and (screen or driver != chosen):
        pg.display.quit()
        raise RuntimeError(f"no window can open: with {_display_tried()} SDL found no screen and fell back to its "
                           f"{driver!r} driver; start an X server or Wayland session there (or Xvfb), "
                           "or write a GIF instead")


def check_display(screen=True):
    """Open and close the display once (about 10 ms): the refusals of :func:`init_display`, before any work."""
    pg = import_pygame()
    init_display(pg, screen)
    pg.display.quit()


class _NoPkgResources:
    """A meta path finder that refuses ``pkg_resources`` to one thread (the one importing pygame).

    Other threads import it as usual, and a copy already in ``sys.modules`` is used as usual
    (finders are asked only for modules not imported yet).
    """

    def __init__(self):
        self.thread = threading.get_ident()

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] == "pkg_resources" and threading.get_ident() == self.thread:
            raise ModuleNotFoundError("pkg_resources is not needed to import pygame", name=name)
        return None


def import_pygame():
    """pygame, imported on first use (an ``ImportError`` saying how to install it when it is missing).

    pygame 2.6's ``pygame.pkgdata`` imports setuptools' ``pkg_resources`` when it can, only
    to look up its own font and icon files: that costs 0.08-0.12 s at every start of a
    program that draws on the 2-core reference machine under load (half of what the rest of
    pygame costs), and with setuptools 67-80
    it prints a ``UserWarning`` that ``pkg_resources`` is deprecated. So while this thread
    imports pygame, a finder refuses it ``pkg_resources`` (:class:`_NoPkgResources`), and
    ``pkgdata`` takes its own fallback (the files next to pygame's ``__file__``, where pip
    puts them). Other threads, and any code afterwards, import ``pkg_resources`` as before.
    ``sys.meta_path`` is replaced, not changed in place, both times, so that an import
    running meanwhile in another thread walks a list that does not move under it.
    """
    try:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        if "pygame" in sys.modules:
            import pygame
        else:
            blocker = _NoPkgResources()
            sys.meta_path = [blocker, *sys.meta_path]
            try:
                import pygame
            finally:
                sys.meta_path = [finder for finder in sys.meta_path if finder is not blocker]
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("rendering needs pygame: pip install pygame") from exc
    return pygame
