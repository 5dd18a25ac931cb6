"""Reading and writing: the scene folder and the formats researchers bring.

Every reader raises ``DataFormatError`` (a ValueError) naming the file, the line or key,
and the problem. Submodules import their heavy dependencies lazily.
"""

from workbench.dataio.errors import DataFormatError

__all__ = ["DataFormatError"]
