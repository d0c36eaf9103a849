"""Serial-number validation and the retest policy, passed into the store (no module-level configuration)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

# Permissive on purpose: the product line's real pattern is configuration (e.g. r"NTARS-\d{6}"), this default
# only refuses what can never be a label (empty, spaces, lower-case noise, absurd length).
DEFAULT_SERIAL_PATTERN = r"[A-Z0-9][A-Z0-9_-]{2,63}"


class SerialNumberError(ValueError):
    """The serial number does not match the configured pattern."""


class RetestLimitError(RuntimeError):
    """The unit may not be tested again (attempts exhausted or scrapped) without a quality disposition."""


@dataclass(frozen=True)
class Policy:
    serial_pattern: str = DEFAULT_SERIAL_PATTERN
    default_max_attempts: int | None = 3
    max_attempts: dict[str, int] = field(default_factory=dict)  # per recipe name
    # Station faults (ERROR, ABORTED, INTERRUPTED) are not the unit's fault, so by default they do not use up
    # one of its attempts; every attempt is still stored and shown.
    counted_outcomes: frozenset[str] = frozenset({"PASS", "FAIL"})

    def check_serial(self, serial: str) -> str:
        if not re.fullmatch(self.serial_pattern, serial or ""):
            raise SerialNumberError(
                f"serial number {serial!r} does not match the configured pattern /{self.serial_pattern}/"
            )
        return serial

    def limit_for(self, recipe_name: str | None) -> int | None:
        if recipe_name is not None and recipe_name in self.max_attempts:
            return self.max_attempts[recipe_name]
        return self.default_max_attempts
