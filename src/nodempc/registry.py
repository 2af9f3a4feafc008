"""Moved to ``nodempc.tracking.registry``. Kept because models registered before the move store a
``python_model`` file that imports ``nodempc.registry.TransitionPyfunc``: they still load."""

from nodempc.tracking.registry import *  # noqa: F403
from nodempc.tracking.registry import TransitionPyfunc  # noqa: F401
