"""Datasets: generation, on-disk format (docs/datasets.md) and readers."""
