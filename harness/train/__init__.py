"""Training: one run of one method, from a resolved config to scored checkpoints.

Owns the method interface and registry (harness.train.method), the training engine, losses,
metrics, device handling and several processes (harness.train.distributed). May import
harness.data and the primitives; never report, run or cli. Methods (the `methods` package and third-party plug-ins) sit beside it: they implement the
interface and are found through the registry, never imported by name.
"""
