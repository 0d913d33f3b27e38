"""Errors a user sees: each carries one clear line, never a traceback from deep inside."""

from __future__ import annotations


class AeroNetError(Exception):
    """Base class of every error AeroNet raises on purpose."""


class ConfigError(AeroNetError, ValueError):
    """A scenario or override is invalid; the message names the key and what is allowed."""


class RegistryError(AeroNetError, LookupError):
    """An unknown, duplicate or unloadable plugin."""


class DeviceError(AeroNetError, RuntimeError):
    """The requested device is not available here."""


class PluginParamsError(ConfigError):
    """A plugin's ``params`` failed its ``Params`` model (or its ``check_scenario`` hook).

    Attributes:
        lines: one message per problem, each naming its key (``params.radius_m: ...``).
    """

    def __init__(self, lines: list[str], head: str = "") -> None:
        self.lines = list(lines)
        super().__init__((head + ": " if head else "") + "; ".join(self.lines))
