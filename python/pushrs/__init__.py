"""pushrs: learn from pushes to predict how a rigid object moves (Kopicki et al.), with a Rust core."""

from pushrs._core import PushrsError, __version__

__all__ = ["PushrsError", "__version__"]
