"""The package's data folders, found through :mod:`importlib.resources`.

``orepack/models/`` lies in the package. ``sample_libraries/`` (and the lab's ``static/``) stay
top-level folders of the repository, where people look for them and edit them; the package
reaches them through the links ``orepack/sample_libraries`` and ``app/static``, so an editable
install reads the repository's folders and the wheel carries a copy of them (package data,
see ``pyproject.toml``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from .errors import OrepackError

__all__ = ["data_dir"]


def data_dir(package: str, name: str) -> Path:
    """The data folder ``name`` of an installed ``package`` as a filesystem path.

    Args:
        package: an importable package (``"orepack"``).
        name: the folder inside it (``"sample_libraries"``, ``"models"``, ``"static"``).

    Raises:
        OrepackError: the package is not installed as files (a zip import) or lacks the folder.
    """
    root = resources.files(package).joinpath(name)
    if not isinstance(root, Path):
        raise OrepackError(
            f"{package}/{name} is not a folder on disk ({type(root).__name__}): "
            "install the package with pip, not as a zip"
        )
    if not root.is_dir():
        raise OrepackError(f"{package} is installed without its data folder {name}/ ({root})")
    return root.resolve()
