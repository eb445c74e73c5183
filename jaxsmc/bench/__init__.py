"""Benchmarks of jaxsmc against the usual alternatives (``jaxsmc bench``, ``studies/benchmarks.py``)."""
