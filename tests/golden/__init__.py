"""Golden runs: seeded inputs (``recipe.py``) and their recorded outputs (``*.json``), compared bit for bit by
``tests/test_golden.py``; ``python -m tests.golden.regenerate`` rewrites the outputs (only in a commit that
says why results changed)."""
