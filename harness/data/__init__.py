"""Data: everything between the files on disk and the tensors a model eats.

Owns the dataset readers (real on-disk formats) and the simulated-LiDAR toy dataset, the label
maps, the split files, the torch Dataset, preprocessing (crop, voxelisation, features,
neighbours), the plane projections, augmentation, batching, the dataset inventory and the
cache of what is derived from data (generated toy datasets, Instance CutMix banks). May import
only the primitives (harness.config, errors, atomic, names, geometry, seeding, jsontext); never
train, report, run or cli.
"""
