"""Type aliases of the public API's annotations (no runtime role)."""
from __future__ import annotations

import os
from collections.abc import Callable
from typing import TypeAlias

#: a file name: a ``str`` or a ``pathlib.Path``
StrPath: TypeAlias = str | os.PathLike[str]

#: a progress callback; what it is passed depends on the solver (its ``progress``
#: parameter says), and what it returns is ignored
Progress: TypeAlias = Callable[..., object]
