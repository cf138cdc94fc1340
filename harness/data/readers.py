"""Dataset name -> reader module; every reader module offers the same functions."""

from __future__ import annotations

from types import ModuleType

from harness.data import pandaset, semantickitti

READERS: dict[str, ModuleType] = {"semantickitti": semantickitti, "pandaset": pandaset}


def reader_for(dataset: str) -> ModuleType:
    """The module with list_frames, list_label_frames, read_scan and read_labels for `dataset`."""
    try:
        return READERS[dataset]
    except KeyError:
        raise ValueError(f"unknown dataset {dataset!r}; known: {', '.join(READERS)}") from None
