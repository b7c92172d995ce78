"""Batch runs on Ray: scenario sweeps and re-evaluation of many recordings (`agrihil batch`).

One run — a simulated scenario at one seed, or one recording replayed through a pipeline — is
one Ray task (:mod:`agrihil.batch.tasks`); :mod:`agrihil.batch.runner` submits them to a
local Ray started for the batch or to an existing cluster, and :mod:`agrihil.batch.report`
turns the per-run summaries into ``batch.json`` / ``batch.csv`` and compares two batches.
Ray, not a home-made pool: the same code runs on a laptop and on a cluster of N nodes.
"""
