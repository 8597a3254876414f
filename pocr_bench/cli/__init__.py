"""The ``pocr-bench`` command line (``python -m pocr_bench.cli``); see :mod:`pocr_bench.cli.main`."""

from .main import build_parser, main

__all__ = ["build_parser", "main"]
