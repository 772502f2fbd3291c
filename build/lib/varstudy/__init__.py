"""varstudy: seed studies of an RL agent, from experiments.yaml to the paper's tables and figures.

Data flows one way: spec -> store (queue) -> scheduler -> worker -> store (records) -> analysis -> report.
"""

__version__ = "0.1.0"
