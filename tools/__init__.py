"""The checkout's tools, each run from the repo root as ``python -m tools.NAME`` (no ``sys.path``
edits: ``-m`` puts the current folder, the repo root, first on the path).

``offboard`` is imported first, before any tool imports numpy: it pins BLAS to one thread per
process (see offboard/__init__.py), which every benchmark here relies on.
"""

import offboard  # noqa: F401
