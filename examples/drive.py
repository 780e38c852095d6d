"""Drive a car round the town with a simple scripted policy, writing PNG frames and a GIF.

The script is qavoid/examples/drive.py, installed with the package (python -m qavoid.examples.drive);
this file runs it from a clone: python examples/drive.py [--fast] [options].
"""
import runpy

if __name__ == "__main__":
    runpy.run_module("qavoid.examples.drive", run_name="__main__", alter_sys=True)
