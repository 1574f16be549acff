"""The older name of :mod:`sneroadseg.workflows.train` (it imports that module)."""
import sys

from .workflows import train as _module

sys.modules[__name__] = _module
