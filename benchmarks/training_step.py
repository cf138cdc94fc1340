"""The setup the step benchmarks share (deterministic_cost.py, thread_dependence.py): one
training batch of a method at a split's recipe, from the first training scans on disk."""

from __future__ import annotations


def training_batch(method_name: str, split_name: str, root: str, scans: int):
    """(pipeline, model in training mode, batch) of `method_name` at its `split_name`
    recipe on the first `scans` training scans under `root`, the model seeded with 0."""
    from harness.data.dataset import part_frames
    from harness.data.readers import reader_for
    from harness.data.splits import load_split
    from harness.seeding import seed_everything
    from harness.train.method import get_method, resolve_config

    split = load_split(split_name)
    reader = reader_for(split.dataset)
    frames = part_frames(split, root, ("train",))[:scans]
    method = get_method(method_name)
    config = resolve_config(method, split, [])
    pipeline = method.pipeline(config, split)
    batch = pipeline.collate(
        [pipeline.evaluation_sample(reader.read(root, f.sequence, f.frame), None) for f in frames]
    )
    seed_everything(0)
    return pipeline, method.build_model(config, split).train(), batch
