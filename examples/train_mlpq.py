"""Train the paper's Q-learning MLP (Algorithm 2) on the train town, test it, save it and its loss curve.

The script is qavoid/examples/train_mlpq.py, installed with the package (python -m qavoid.examples.train_mlpq);
this file runs it from a clone: python examples/train_mlpq.py [--fast] [options].
"""
import runpy

if __name__ == "__main__":
    runpy.run_module("qavoid.examples.train_mlpq", run_name="__main__", alter_sys=True)
