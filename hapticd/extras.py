"""How to install what an optional feature needs, said so that it works from a clone.

hapticd is installed from a clone (``pip install .``), not from an index, so a hint
that names the extra after the project's name fails for most users. A hint names the
package itself, which is on PyPI, and the extra as it is installed from the clone's
root (``'.[live]'``).
"""

from __future__ import annotations

__all__ = ["install_hint", "UPGRADE_HINT"]

# Optional extra -> what pip installs for it (pyproject.toml's optional-dependencies).
_PACKAGES = {
    "live": "foxglove-sdk", "pandas": "pandas", "mat": "scipy", "parquet": "pyarrow",
    "fast": "numba", "cluster": "'dask[distributed]' numba", "can": "canopen",
    "nidaqmx": "nidaqmx", "serial": "pyserial",
}

# A newer hapticd, for a log written by one: from the clone, as it was installed.
UPGRADE_HINT = "in the hapticd clone: git pull, then python -m pip install ."


def install_hint(extra: str) -> str:
    """``pip install PACKAGE`` for the optional ``extra``, and the extra from a clone:
    ``python -m pip install foxglove-sdk (or, in the hapticd clone: python -m pip
    install '.[live]')``."""
    return (f"python -m pip install {_PACKAGES[extra]} (or, in the hapticd clone: "
            f"python -m pip install '.[{extra}]')")
