"""Config validation errors that LeRobot's command line reports as they are.

``lerobot-train`` / ``lerobot-eval`` build configs through draccus, which wraps every ``ValueError``
or ``TypeError`` raised while a config class is instantiated in "Couldn't instantiate class ... using
the given arguments." and drops the original message; only its ``DecodingError`` passes through
unchanged, and LeRobot prints that as ``error: <message>`` as the last line. So the config classes
of this package validate with plain ``ValueError`` s and convert them with :func:`reported_by_cli`.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from draccus.utils import DecodingError


class InvalidConfigError(DecodingError):
    """A config value is invalid; the message names the field, the accepted values and the fix."""

    def __init__(self, message: str) -> None:
        # An empty key path: the message already names the field (`policy.loss`, `env.object`),
        # and draccus prefixes nothing to it.
        super().__init__((), message)


@contextmanager
def reported_by_cli(where: str = "") -> Iterator[None]:
    """Re-raise a ``ValueError`` of the block as :class:`InvalidConfigError`, its message prefixed by ``where``."""
    try:
        yield
    except ValueError as e:
        raise InvalidConfigError(f"{where}: {e}" if where else str(e)) from e


class PolicyPathError(InvalidConfigError, FileNotFoundError):
    """``--policy.path`` names a local directory without a pretrained config; the message names the one to pass.

    A draccus ``DecodingError`` (``lerobot-eval`` loads the config while it parses its flags, and
    prints this as ``error: <message>``) and a ``FileNotFoundError`` (what LeRobot raises there, for
    callers that catch it).
    """


class DatasetRootError(FileNotFoundError):
    """``--dataset.root`` names a directory that holds no LeRobot dataset (no ``meta/info.json``)."""
