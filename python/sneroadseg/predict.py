"""The older name of :mod:`sneroadseg.workflows.predict` (it imports that module)."""
import sys

from .workflows import predict as _module

sys.modules[__name__] = _module
