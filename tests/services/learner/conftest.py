"""Learner tests import their helpers module from this folder (fixtures: tests/services/conftest.py)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))  # for learner_test_helpers
