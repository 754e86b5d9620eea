"""Benchmarks: each ``bench_<name>.py`` module has ``run(quick: bool) -> list[Row]``."""
