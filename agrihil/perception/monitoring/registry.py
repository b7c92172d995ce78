"""The monitoring's segmenters by name (``monitoring.segmenter`` in a vehicle file,
``agrihil monitor --segmenter``); the learned one loads torch only when picked."""

from __future__ import annotations

from agrihil.perception.monitoring.segmenter import ClassicalSegmenter, Segmenter

SEGMENTERS = ("classical", "learned")


def make_segmenter(name: str) -> Segmenter:
    """The segmenter called ``name``."""
    if name == "classical":
        return ClassicalSegmenter()
    if name == "learned":
        from agrihil.perception.monitoring.learned import LearnedSegmenter

        return LearnedSegmenter()
    raise ValueError(f"segmenter {name!r}: expected one of {', '.join(SEGMENTERS)}")
