"""jaxplore: embodied agents that explore procedural apartments, map them and describe them."""
import os as _os

# Everything runs offline (no hub downloads), and transformers is used for tokenizers only:
# its "PyTorch was not found" advice is noise here.
_os.environ.setdefault("HF_HUB_OFFLINE", "1")
_os.environ.setdefault("TRANSFORMERS_NO_ADVISORY_WARNINGS", "1")

__version__ = "0.1.0"
