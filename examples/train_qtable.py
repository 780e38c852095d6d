"""Train the tabular Q-learner (Algorithm 1) on the train town, test it, save it and its TD-error curve.

The script is qavoid/examples/train_qtable.py, installed with the package (python -m qavoid.examples.train_qtable);
this file runs it from a clone: python examples/train_qtable.py [--fast] [options].
"""
import runpy

if __name__ == "__main__":
    runpy.run_module("qavoid.examples.train_qtable", run_name="__main__", alter_sys=True)
