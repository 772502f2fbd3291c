"""An agent module whose train function was never marked @agent: importable and callable, not an agent."""

from agents.records import EpisodeRecord


def train(context, emit):  # type: ignore[no-untyped-def]
    emit(EpisodeRecord(100, 50, 0, 1.0, 100))
