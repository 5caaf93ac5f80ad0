"""Helpers shared by the test modules, imported as ``support.<module>``.

``tests/`` is on ``sys.path`` through the ``pythonpath`` setting of pytest in
``pyproject.toml``; fixtures live in ``tests/conftest.py``.
"""
