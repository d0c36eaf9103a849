"""The locks (requirements/lock*.txt) agree with pyproject.toml's pins, carry a hash for every package, and are
what this environment has installed: a fresh clone's `scripts/bootstrap.sh dev` installs exactly them."""

from __future__ import annotations

import importlib.metadata as md
import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PIN = re.compile(r"^([A-Za-z0-9_.\-]+)(?:\[[^\]]*\])?==([^\s;\\]+)")


def norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def lock(name: str) -> dict[str, tuple[str, int]]:
    """{package: (version, number of hashes)} of one lock file."""
    out: dict[str, tuple[str, int]] = {}
    current = None
    for line in (ROOT / "requirements" / name).read_text().splitlines():
        if (m := PIN.match(line)) is not None:
            current = norm(m.group(1))
            out[current] = (m.group(2), 0)
        elif current and line.strip().startswith("--hash=sha256:"):
            version, n = out[current]
            out[current] = (version, n + 1)
    return out


def pins(reqs: list[str]) -> dict[str, str]:
    found = {}
    for r in reqs:
        m = PIN.match(r)
        assert m, f"pyproject.toml: {r!r} is not pinned with =="
        found[norm(m.group(1))] = m.group(2)
    return found


@pytest.mark.parametrize(("lockfile", "groups"), [("lock.txt", ()), ("lock-dev.txt", ("dev",))])
def test_the_lock_holds_every_pin_of_pyproject_and_a_hash_for_every_package(lockfile, groups):
    locked = lock(lockfile)
    wanted = pins(PYPROJECT["project"]["dependencies"])
    for g in groups:
        wanted |= pins(PYPROJECT["project"]["optional-dependencies"][g])
    wanted |= pins(PYPROJECT["build-system"]["requires"])  # installed without build isolation
    stale = {k: (v, locked.get(k, (None,))[0]) for k, v in wanted.items() if locked.get(k, (None,))[0] != v}
    assert not stale, f"pyproject.toml and {lockfile} disagree (run scripts/lock.sh): {stale}"
    unhashed = [k for k, (_, n) in locked.items() if n == 0]
    assert not unhashed, unhashed
    assert len(locked) > len(wanted)  # the transitive dependencies are locked too


def test_the_runtime_lock_is_the_dev_lock_without_the_test_tools():
    run, dev = lock("lock.txt"), lock("lock-dev.txt")
    differ = {k: (v[0], dev.get(k, (None,))[0]) for k, v in run.items() if dev.get(k, (None,))[0] != v[0]}
    assert not differ, f"a package locked at two versions (run scripts/lock.sh): {differ}"


def test_this_environment_is_exactly_the_dev_lock():
    locked = {k: v for k, (v, _) in lock("lock-dev.txt").items()}
    installed = {norm(d.metadata["Name"]): d.version for d in md.distributions()}
    wrong = {k: (v, installed.get(k)) for k, v in locked.items() if installed.get(k) != v}
    assert not wrong, f"installed versions differ from the lock (run scripts/bootstrap.sh dev): {wrong}"
    extra = set(installed) - set(locked) - {"nt-ars-station", "pip"}
    assert not extra, f"installed but not locked: {sorted(extra)}"
