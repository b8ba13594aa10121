"""The learner service: ingests transitions, trains, broadcasts weights (see core.py, main.py)."""
