"""Running: turning a request (method, split, seeds) into finished, trustworthy records.

Owns the repeat loop (runner), what is refused before training (preflight), run identity (run
sets), what a record holds (schema) and its storage (records), run locks (locks), where a result
came from (provenance), launchers (local, torchrun, SLURM), tracking, external methods, export
of predictions, the benchmark and `reproduce`. May import report, train, data and the
primitives; never cli.
"""
