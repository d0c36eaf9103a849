"""Programs from Debian that some tests run (caddy, docker-compose, psql): `scripts/test.sh` installs them.
Missing on a workstation, such a test is skipped; under CI=true it fails, so a CI run never passes quietly
without them (as with PostgreSQL and Chromium)."""

from __future__ import annotations

import os
import shutil

import pytest


def require_tool(command: str, package: str, why: str = "") -> str:
    path = shutil.which(command)
    if path is None:
        msg = f"`{command}` is not installed (apt-get install {package}){': ' + why if why else ''}"
        if os.environ.get("CI") == "true":
            pytest.fail(msg)
        pytest.skip(msg)
    return path
