"""The package imports, its compiled core loads, and the CLI answers --help."""
import subprocess
import sys

import sneroadseg
from sneroadseg import _core


def test_core_loads():
    assert _core.max_threads() >= 1


def test_cli_help_lists_commands():
    out = subprocess.run([sys.executable, "-m", "sneroadseg", "--help"],
                         capture_output=True, text=True, check=True).stdout
    assert "sneroadseg" in out


def test_version():
    assert sneroadseg.__version__.count(".") == 2


def test_console_entry_point_help():
    # The installed `sneroadseg` script calls cli.main() in a bare interpreter
    # (no runpy), so nothing may rely on modules that `-m` happens to import.
    code = "import sys; from sneroadseg.cli import main; sys.exit(main(['--help']))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    for command in ("demo", "normals", "evaluate", "bev", "synth", "depth", "train", "predict", "export"):
        assert command in out.stdout
