"""Data: everything between the files on disk and the tensors a model eats.

Owns the dataset registry (harness.data.readers: one module per dataset, with its reader, label
map and split defaults, found through the "harness.datasets" entry points), the simulated-LiDAR
toy dataset, the split files, the torch Dataset, preprocessing (crop, voxelisation, features,
neighbours), the plane projections, augmentation, batching, the dataset inventory and the cache
of what is derived from data (generated toy datasets, Instance CutMix banks). May import only
the primitives (harness.config, errors, atomic, names, geometry, seeding, jsontext, plugins);
never train, report, run or cli.
"""
