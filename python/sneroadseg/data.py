"""The older name of :mod:`sneroadseg.workflows.data` (it imports that module)."""
import sys

from .workflows import data as _module

sys.modules[__name__] = _module
