"""Recipe texts for the tests: the standard recipe, and a small verification-only one."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STANDARD = ROOT / "recipes" / "nt-ars-standard.toml"

HEAD = """\
[recipe]
name = "small"
version = "0.1"
product = "NT-ARS"

[motion]
velocity = 180.0
accel = 360.0
turn_velocity = 120.0
settle = 0.5

[stream]
rate_hz = 100

[limits]
"noise.accel" = { high = 600.0, unit = "ug/sqrtHz" }
"noise.gyro" = { high = 0.03, unit = "deg/s/sqrtHz" }
"link.frame_error_rate" = { high = 0.001, unit = "1" }
"link.sample_loss" = { high = 0.001, unit = "1" }
"temperature" = { low = 0.0, high = 60.0, unit = "degC" }
"verify.*.err" = { low = -0.5, high = 0.5, unit = "deg" }
"""


def small(*steps: str) -> str:
    """A verification-only recipe (no calibration) with these [[steps]] bodies."""
    return HEAD + "".join(f"\n[[steps]]\n{body.strip()}\n" for body in steps)


def standard_text() -> str:
    return STANDARD.read_text(encoding="utf-8")


def write(tmp_path: Path, text: str | bytes, name: str = "r.toml") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p
