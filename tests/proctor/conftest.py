"""proctor tests import their helpers module from this folder."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))  # for train_test_helpers
