"""The package imports, its compiled core loads, and the CLI answers --help."""
import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

import sneroadseg
from sneroadseg import _core


def test_core_loads():
    assert _core.max_threads() >= 1


def test_cli_help_lists_commands():
    out = subprocess.run([sys.executable, "-m", "sneroadseg", "--help"],
                         capture_output=True, text=True, check=True).stdout
    from sneroadseg.cli import COMMANDS

    modules = {p.stem for p in (Path(sneroadseg.__file__).parent / "cli").glob("*.py")
               if not p.stem.startswith("_")}
    assert {module for module, _ in COMMANDS.values()} == modules   # every command module is registered
    for name, (_, help_) in COMMANDS.items():                         # and listed with its help
        assert re.search(rf"^\s+{name}\s+{re.escape(help_.split()[0])}\b", out, re.M), (name, out)


def test_version():
    assert sneroadseg.__version__.count(".") == 2


def test_the_version_is_written_once():
    """pyproject.toml takes the version from __init__.py; the installed metadata carries it."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())
    assert "version" not in project["project"] and "version" in project["project"]["dynamic"]
    provider = project["tool"]["scikit-build"]["metadata"]["version"]
    assert provider["input"] == "python/sneroadseg/__init__.py"
    assert len(re.findall(r"^__version__ = ", (root / provider["input"]).read_text(), re.M)) == 1
    assert importlib.metadata.version("sneroadseg") == sneroadseg.__version__


def test_console_entry_point_help():
    # The installed `sneroadseg` script calls cli.main() in a bare interpreter
    # (no runpy), so nothing may rely on modules that `-m` happens to import.
    code = "import sys; from sneroadseg.cli import main; sys.exit(main(['--help']))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    for command in ("demo", "normals", "evaluate", "bev", "synth", "depth", "train", "predict", "export"):
        assert command in out.stdout
