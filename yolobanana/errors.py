"""Exceptions the command line turns into one-line messages (SPEC §7)."""

from __future__ import annotations

from os import PathLike
from pathlib import Path


class InputError(ValueError):
    """Bad user input: a file that cannot be read, a malformed calibration, an impossible box.

    ``str(err)`` is the one line the CLI prints: ``"<path>: <problem>"`` when a path is known.
    """

    def __init__(self, message: str, path: str | PathLike | None = None):
        self.path = None if path is None else str(path)
        self.message = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


def path_argument(value, what: str) -> Path:
    """``value`` as a :class:`~pathlib.Path`, or an :class:`InputError` saying that ``what`` takes a path
    (a number or an array passed where a file name belongs would otherwise surface as a ``TypeError``
    from deep inside ``os``)."""
    if not isinstance(value, (str, PathLike)):
        raise InputError(f"{what} takes a path (str or os.PathLike), got {type(value).__name__}")
    if not str(value).strip():  # Path("") is ".", which would be named as the file not found
        raise InputError(f"{what}: the path is empty")
    return Path(value)


class MissingExtraError(ImportError):
    """An optional dependency is absent; the message names the extra that installs it."""

    def __init__(self, package: str, extra: str, what: str = ""):
        self.package = package
        self.extra = extra
        purpose = f" for {what}" if what else ""
        super().__init__(
            f"{package} is needed{purpose} but is not installed: pip install 'yolobanana[{extra}]'"
        )


def require(module: str, extra: str, what: str = ""):
    """Import and return ``module``, or raise :class:`MissingExtraError` naming ``extra``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(module.split(".")[0], extra, what) from exc
