"""Benchmarks that print figures and assert nothing: ``python -m benchmarks`` runs them all (see
:mod:`benchmarks.__main__`); ``benchmarks/core.py``, ``env.py``, ``vector.py`` and
``planners.py`` also run on their own as scripts."""
