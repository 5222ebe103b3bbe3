"""Stage 2, `factory merge` and after: a job output merged into a versioned dataset folder, its audit, statistics,
report, diff, readers (PyTorch, Ray Data), and exports (gqcnn, Parquet). Imports :mod:`factory.generation` and
:mod:`factory.core`."""
