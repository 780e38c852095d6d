"""The docs' figures are what docs/make_figures.py makes today: each is made again into a scratch
folder and compared pixel for pixel with the committed file (the figures are seeded, so the same
code gives the same pixels); a figure whose code, parameters or library changed shows as stale,
with the command that remakes it. The reflex GIF of the index is also checked to show driving
from its first frame to its last.
"""
import importlib.util
import pathlib

import numpy as np
import pytest

DOCS = pathlib.Path(__file__).resolve().parent.parent / "docs"


def _make_figures():
    spec = importlib.util.spec_from_file_location("make_figures", DOCS / "make_figures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


MAKE = _make_figures()


def frames(path):
    """Every frame of a PNG or GIF as (H, W, 3) uint8 arrays, decoded (not the file's bytes)."""
    from PIL import Image, ImageSequence

    with Image.open(path) as image:
        return [np.asarray(frame.convert("RGB")) for frame in ImageSequence.Iterator(image)]


@pytest.mark.parametrize("name", sorted(MAKE.FIGURE_FUNCTIONS))
def test_a_committed_figure_is_what_make_figures_makes_today(name, tmp_path):
    made = MAKE.FIGURE_FUNCTIONS[name](tmp_path)
    committed = DOCS / "figures" / made.name
    assert committed.exists(), f"docs/figures/{made.name} is missing: run python docs/make_figures.py {name}"
    new, old = frames(made), frames(committed)
    same = len(new) == len(old) and all(a.shape == b.shape and np.array_equal(a, b) for a, b in zip(new, old))
    assert same, f"docs/figures/{made.name} is stale: run python docs/make_figures.py {name} and commit it"


def test_the_reflex_gif_drives_for_its_whole_length(tmp_path):
    gif = frames(DOCS / "figures" / "drive-reflex.gif")
    assert len(gif) > 50
    # rocking on the spot, or standing, repeats a frame two frames later (or at once)
    stuck = [i for i in range(2, len(gif)) if np.array_equal(gif[i], gif[i - 2]) or np.array_equal(gif[i], gif[i - 1])]
    assert not stuck, f"the reflex GIF repeats itself from frame {stuck[0]} on: pick another start (REFLEX_SEED)"


def test_the_reflex_gifs_start_drives_every_step_forward_without_a_crash():
    from qavoid import Action, World

    reflex = MAKE._reflex()
    world = World(layout="train", sensors=7, seed=MAKE.REFLEX_SEED)
    _, info = world.reset(seed=MAKE.REFLEX_SEED)
    start, reversed_steps = np.array(info["pose"][:2]), 0
    for _ in range(120):
        action = reflex(info["distances"], world.sensor_angles)
        reversed_steps += action == Action.REVERSE
        _, _, terminated, truncated, info = world.step(action)
        assert not (terminated or truncated)
    assert reversed_steps == 0 and np.linalg.norm(np.array(info["pose"][:2]) - start) > 50  # m from where it began
