"""Runnable examples, installed with the package: ``python -m qavoid.examples.NAME [--fast]``.

- ``drive``: a hand-written reflex drives the town, writing PNG frames and a GIF.
- ``train_qtable``: Algorithm 1 (tabular Q-learning) on the train town, scored on the test town.
- ``train_mlpq``: Algorithm 2 (Q-learning with the MLP and replay), scored the same way.

Each writes into ``./out/NAME`` of the working directory and takes ``--fast`` (a few steps, for
the test suite). In a clone of the repository, ``python examples/NAME.py`` runs the same script.
The Raspberry Pi's programs live in the repository's ``examples/pi/`` (they are for the car).
"""
