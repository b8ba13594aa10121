"""The evaluator service (core.py, main.py) and `proctor watch` (watch.py)."""
