"""A tiny stand-in for an external method, run by the harness through command templates.

train LIST WORKDIR: learn the most frequent raw label per 0.25 m height band.
predict LIST WORKDIR PREDICTIONS [--short]: write one raw-id .label per scan (--short: one
point too few, to test the harness's check).
"""

import json
import sys
from pathlib import Path

import numpy as np


def scans(list_file):
    for line in Path(list_file).read_text().split("\n"):
        if line.strip():
            sequence, frame, path = line.split()
            yield sequence, frame, Path(path)


def band(points):
    return np.clip(np.floor((points[:, 2] + 3.0) / 0.25).astype(int), 0, 39)


def train(list_file, workdir):
    votes = np.zeros((40, 300), dtype=np.int64)
    for _, _, path in scans(list_file):
        points = np.fromfile(path, dtype="<f4").reshape(-1, 4)
        raw = (
            np.fromfile(
                str(path).replace("velodyne", "labels").replace(".bin", ".label"), dtype="<u4"
            )
            & 0xFFFF
        )
        np.add.at(votes, (band(points), np.minimum(raw, 299)), 1)
    votes[:, 0] = 0  # never predict unlabeled
    Path(workdir, "model.json").write_text(json.dumps(votes.argmax(axis=1).tolist()))


def predict(list_file, workdir, predictions, short=False):
    table = np.array(json.loads(Path(workdir, "model.json").read_text()))
    for sequence, frame, path in scans(list_file):
        points = np.fromfile(path, dtype="<f4").reshape(-1, 4)
        out = Path(predictions, "sequences", sequence, "predictions", f"{int(frame):06d}.label")
        out.parent.mkdir(parents=True, exist_ok=True)
        labels = table[band(points)].astype("<u4")
        labels[::50] = 0  # "unlabeled" on every 50th point: the harness counts misses
        (labels[:-1] if short else labels).tofile(out)


if __name__ == "__main__":
    command, *rest = sys.argv[1:]
    if command == "train":
        train(*rest)
    elif command == "predict":
        predict(*rest[:3], short="--short" in rest)
    else:
        sys.exit(3)
