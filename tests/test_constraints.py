"""The pinned set-up: constraints.txt names every installed package at its installed version.

scripts/setup.sh installs through ``pip -c constraints.txt``; this test is what
notices a package that came in unpinned (a new dependency of a dependency) or
a pin that no longer matches what set-up installs.
"""
from __future__ import annotations

import importlib.metadata as md
import re
from pathlib import Path

CONSTRAINTS = Path(__file__).resolve().parents[1] / "constraints.txt"
_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)$")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def read_pins(text: str) -> dict[str, str]:
    """``{normalised name: version}`` of a constraints file; anything but ``name==version`` is refused."""
    pins: dict[str, str] = {}
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = _PIN.match(line)
        assert m, f"constraints.txt:{number}: {raw!r} is not an exact pin (name==version)"
        name = _norm(m.group(1))
        assert name not in pins, f"constraints.txt:{number}: {m.group(1)} is pinned twice"
        pins[name] = m.group(2)
    return pins


def _same(installed: str, pinned: str) -> bool:
    # torch's CPU wheel is 2.13.0+cpu; a pin without a local label matches it (PEP 440).
    return installed == pinned or ("+" not in pinned and installed.split("+", 1)[0] == pinned)


def test_read_pins_refuses_ranges_and_duplicates():
    assert read_pins("# c\nNumPy==2.0.1  # why\nscikit_build_core==1.2\n") == {
        "numpy": "2.0.1", "scikit-build-core": "1.2"}
    for bad in ("numpy>=2", "numpy", "numpy==1\nnumpy==2"):
        try:
            read_pins(bad)
        except AssertionError:
            continue
        raise AssertionError(f"{bad!r} was accepted")


def test_every_installed_package_is_pinned_at_its_version():
    pins = read_pins(CONSTRAINTS.read_text())
    installed = {_norm(d.metadata["Name"]): d.version for d in md.distributions()}
    installed.pop("sneroadseg", None)
    unpinned = sorted(f"{n}=={v}" for n, v in installed.items() if n not in pins)
    differs = sorted(f"{n}: installed {v}, pinned {pins[n]}" for n, v in installed.items()
                     if n in pins and not _same(v, pins[n]))
    assert not unpinned, f"installed but not in constraints.txt: {unpinned} (scripts/refresh-constraints.sh)"
    assert not differs, f"installed versions differ from constraints.txt: {differs}"


def test_every_pin_is_installed():
    # A pin nothing installs is dead weight that hides the real set from a reader.
    pins = read_pins(CONSTRAINTS.read_text())
    installed = {_norm(d.metadata["Name"]) for d in md.distributions()}
    assert sorted(set(pins) - installed) == []
