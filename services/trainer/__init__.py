"""Trainer services: read aligned datasets, learn models (``learning/``), write artifacts."""
