"""Benchmarks. Each ``bench_*.py`` module has ``run() -> list[Row]``; ``python -m bench`` runs them all."""
