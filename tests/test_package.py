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
