"""The older name of :mod:`sneroadseg.workflows.demo` (it imports that module)."""
import sys

from .workflows import demo as _module

sys.modules[__name__] = _module
