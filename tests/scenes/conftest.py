import os
import sys

# Let `python -m pytest tests/scenes` import jaxplore from a checkout without installing it.
sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..")))
