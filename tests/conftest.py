"""Test-wide settings: headless rendering and plotting, no display needed."""
import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

# CI runs the same hypothesis examples every time (derandomize), so that a landing never
# depends on the luck of a draw; local runs keep exploring new examples.
try:
    from hypothesis import settings
except ImportError:  # pragma: no cover - hypothesis is in the dev extra
    settings = None
if settings is not None:
    settings.register_profile("ci", derandomize=True, print_blob=True)
    if os.environ.get("CI"):
        settings.load_profile("ci")
