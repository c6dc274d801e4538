"""The bridge's configuration: the bodies to publish (role -> QTM name), QTM's address, the
stream rate, timeouts and backoff; and the errors that stop the bridge at start."""

from __future__ import annotations

import re
from dataclasses import dataclass

from slung_wire.checks import check_number
from slung_wire import codec, keys
from mocap_bridge.errors import BridgeConfigReason, BridgeError


class BridgeConfigError(BridgeError, ValueError):
    """The bridge's configuration does not match what QTM serves (fatal at start); ``reason``:
    a :class:`BridgeConfigReason`."""

    reason: BridgeConfigReason


class QtmVersionRefused(BridgeConfigError):
    """QTM refused the RT protocol version asked for (``--protocol-version``)."""

    reason = BridgeConfigReason.PROTOCOL_VERSION_REFUSED


@dataclass(frozen=True)
class BodySpec:
    """One configured body: the role the app knows it by, and its name in QTM."""

    role: str
    qtm_name: str

    def __post_init__(self):
        if not self.role or len(self.role.encode("utf-8")) > codec.MAX_ROLE_LEN or not self.role.isascii():
            raise ValueError(f"role: must be 1..{codec.MAX_ROLE_LEN} ASCII characters, got {self.role!r}")
        if not self.qtm_name:
            raise ValueError(f"qtm_name: empty name for role {self.role!r}")


def parse_body_spec(text: str) -> BodySpec:
    """``"ROLE=NAME"`` -> :class:`BodySpec` (ValueError naming the problem)."""
    role, eq, name = text.partition("=")
    if not eq or not role.strip() or not name.strip():
        raise ValueError(f"--body {text!r}: expected ROLE=NAME, e.g. vehicle=quad1")
    return BodySpec(role.strip(), name.strip())


@dataclass(frozen=True)
class BridgeConfig:
    """Validated bridge settings (times in seconds, rate in Hz)."""

    qtm_host: str
    bodies: tuple[BodySpec, ...]
    qtm_port: int = 22223
    prefix: str = keys.DEFAULT_PREFIX
    rate_hz: float | None = None  # None: every frame ("allframes")
    protocol_version: str = "1.25"
    connect_timeout_s: float = 3.0
    command_timeout_s: float = 3.0
    backoff_initial_s: float = 0.2
    backoff_max_s: float = 5.0
    stall_timeout_s: float = 3.0
    status_period_s: float = 1.0

    def __post_init__(self):
        if not self.qtm_host:
            raise ValueError("qtm_host: empty")
        if not (isinstance(self.qtm_port, int) and 0 < self.qtm_port < 65536):
            raise ValueError(f"qtm_port: must be 1..65535, got {self.qtm_port!r}")
        if not self.bodies:
            raise ValueError("bodies: configure at least one --body ROLE=NAME")
        roles = [b.role for b in self.bodies]
        if len(set(roles)) != len(roles):
            raise ValueError(f"bodies: duplicate roles in {roles}")
        names = [b.qtm_name for b in self.bodies]
        if len(set(names)) != len(names):
            raise ValueError(f"bodies: one QTM name mapped to two roles in {names}")
        if len(self.bodies) > codec.MAX_BODIES:
            raise ValueError(f"bodies: at most {codec.MAX_BODIES}")
        keys.validate_prefix(self.prefix)
        if not re.fullmatch(r"[0-9]+\.[0-9]+", str(self.protocol_version)):
            raise ValueError(f"protocol_version: expected MAJOR.MINOR such as 1.25, got {self.protocol_version!r}")
        if self.rate_hz is not None:
            check_number("rate_hz", self.rate_hz, lo=0.0)
        for name in ("connect_timeout_s", "command_timeout_s", "backoff_initial_s", "backoff_max_s",
                     "stall_timeout_s", "status_period_s"):
            check_number(name, getattr(self, name), lo=0.0)
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s: must be >= backoff_initial_s")

    @property
    def frames_arg(self) -> str:
        return "allframes" if self.rate_hz is None else f"frequency:{self.rate_hz:g}"
