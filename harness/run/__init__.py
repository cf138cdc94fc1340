"""Running: turning a request (method, split, seeds) into finished, trustworthy records.

Owns the repeat loop, run identity (run sets), the record schema and storage, locks, launchers
(local, torchrun, SLURM), tracking, external methods, export of predictions, the benchmark and
`reproduce`. May import report, train, data and the primitives; never cli.
"""
