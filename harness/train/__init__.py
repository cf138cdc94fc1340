"""Training: one run of one method, from a resolved config to scored checkpoints.

Owns the method interface and registry (harness.train.method; methods are found through the
"harness.methods" entry points), the recipes (harness.train.recipe: a method's defaults per
setup, as YAML), the training engine, losses, metrics, device handling and several processes
(harness.train.distributed). May import harness.data and the primitives; never report, run or
cli. Methods (the `methods` package and third-party plug-ins) sit beside it: they implement the
interface and are found through the registry, never imported by name.
"""
