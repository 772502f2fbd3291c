"""agents: a faithful PyTorch DrQ-v2 on dm-control, with every modification of the paper as a config field.

Importable and testable without varstudy: the train loop reports typed records through a callback.
"""
