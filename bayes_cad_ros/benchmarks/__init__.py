"""Benchmark sections of ``bayes-cad bench``, one module per topic (not tests: measurements).

Each module exposes the functions ``bench.py`` calls to print its table; speed goals live
here, never in timed tests.
"""
