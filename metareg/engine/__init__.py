"""The engine that runs the core: ``batching`` (seeded, step-indexed batches), ``train``
(``Trainer``), ``evaluate`` (metrics over a dataset for a model or a baseline) and
``checkpoint`` (atomic writes, safe loads)."""
