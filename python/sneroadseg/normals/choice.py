"""Which normal estimator a model's input is made with, carried from training to prediction.

A network trained on one estimator's normals sees another's as a shifted
input distribution, so the choice is recorded in every checkpoint
(``extra["normals"]``) and prediction uses the recorded choice unless told
otherwise. Checkpoints without the record were trained on SNE+ at radius 1.

>>> import numpy as np
>>> choice = NormalChoice("inverse_depth_fit", 10)
>>> choice.label
'inverse_depth_fit r=10'
>>> NormalChoice.from_record(choice.to_record()) == choice
True
>>> NormalChoice.from_record(None)              # an older checkpoint
NormalChoice(method='sne_plus', radius=1)
>>> choice.compute(np.full((4, 5), 2.0, np.float32), (100.0, 100.0, 2.0, 2.0))[1, 1].tolist()
[0.0, 0.0, -1.0]
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._inputs import check_options


@dataclass(frozen=True)
class NormalChoice:
    """A normal estimator and its window radius (see :func:`sneroadseg.normals.estimate_normals`)."""

    method: str = "sne_plus"
    radius: int = 1

    def __post_init__(self) -> None:
        check_options(self.method, "central", self.radius, None)

    @property
    def label(self) -> str:
        return f"{self.method} r={self.radius}"

    def compute(self, depth: np.ndarray, K) -> np.ndarray:
        """H x W x 3 float32 normals, 0 where invalid."""
        from .estimators import estimate_normals

        n = np.asarray(estimate_normals(depth, K, self.method, radius=self.radius), dtype=np.float32)
        return np.nan_to_num(n, nan=0.0, posinf=0.0, neginf=0.0)

    def to_record(self) -> dict[str, Any]:
        return {"method": self.method, "radius": int(self.radius)}

    @classmethod
    def from_record(cls, record: Mapping[str, Any] | None, where: str = "checkpoint") -> NormalChoice:
        """The choice stored by :meth:`to_record`; ``None`` (no record) is SNE+ at radius 1."""
        if record is None:
            return cls()
        if not isinstance(record, Mapping) or not {"method", "radius"} <= set(record):
            raise ValueError(f"{where}: extra['normals'] must hold 'method' and 'radius', got {record!r}")
        try:
            return cls(str(record["method"]), int(record["radius"]))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: unusable normals record {dict(record)!r}: {exc}") from None


DEFAULT = NormalChoice()
