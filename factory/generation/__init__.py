"""Stage 1, `factory run`: objects and their records, the job plan, Ray scheduling of object and shard tasks, the
ledger, shard files and the job output folder. Imports only :mod:`factory.core` (and ``workers``)."""
