"""phototaxis in Python: the payloads a learner reads and writes on a robot's streams.

`phototaxis.payloads` holds them as ctypes structures with the memory layout of the Rust
types in `shared-types/src/payloads/` (a test of the repository fails when the two part).
"""

from . import payloads

__all__ = ["payloads"]
