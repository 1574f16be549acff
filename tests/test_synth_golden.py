"""Stored hashes of rendered synthetic scenes: a change of the scene sampler's random draw order
(or of any draw's range) changes the scenes of every set, and fails here.

Each seed's three scenes ``(seed, 0..2)`` are rendered at 160 x 48; the hashes are sha256 of the
bytes of their RGB images, exact depths and freespace labels, in scene order.

NumPy picks its SIMD loops for the running CPU, and its AVX2 and AVX-512 loops of the
transcendental functions (used in shading) round a few results differently from its baseline
loops: the RGB image then differs in its last bits. The scenes are therefore rendered in a child
process with NumPy held to its x86-64 baseline loops (``NPY_DISABLE_CPU_FEATURES``), which every
x86-64 CPU runs the same way; the hashes were made with NumPy 2.4.6 (the pinned version).
"""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

#: NumPy's dispatched x86-64 feature levels above the baseline (X86_V2).
_ABOVE_BASELINE = "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"

_RENDER = """
import hashlib, json
import numpy as np
from sneroadseg.synth import SceneConfig, render, sample_scene

config = SceneConfig(size=(160, 48))
out = {}
for seed in (0, 1, 2):
    h = {k: hashlib.sha256() for k in ("rgb", "depth", "label")}
    for i in range(3):
        f = render(sample_scene((seed, i), config))
        h["rgb"].update(np.ascontiguousarray(f.rgb).tobytes())
        h["depth"].update(np.ascontiguousarray(f.depth).tobytes())
        h["label"].update(np.ascontiguousarray(f.freespace).tobytes())
    out[str(seed)] = {k: v.hexdigest() for k, v in h.items()}
print(json.dumps(out))
"""

GOLDEN = {
    "0": {"rgb": "750b19d1d01ad042cf0b74d47cbb3f7073e725df49ded29e8a3fcd84dbbcb78f",
          "depth": "a7a6c162ee4e8b56550e9a8a7d5db104128d516f29677050a70cb1dd6908b96f",
          "label": "351d0ed62d586ec290196bb283de21715f7b503de56c3bf7334a1b21f8e8c6fb"},
    "1": {"rgb": "766eeb55a2dd0d6e81c7820574c3b90b3fc103cf5a71255f889b3c836d084aa2",
          "depth": "a77209323d1dd664d267f4f5d34c2a06bbd48f2c64027b8450d6878e1bbe63bd",
          "label": "ded3b458a9b3b658eaa4695883c88fe1b26ceb7883866048dd7a49f0938cec3b"},
    "2": {"rgb": "63048f05a233b205972e9962af392fccaf8747792d5696d870c2b658d0f953b7",
          "depth": "9fed92651dd2413b851268db31fe36118dca7f324aae0ca31986612deba4b634",
          "label": "65ea9227d14a0c9c98d4b95575ce1699cfa163f4fc286cca1edda73c9710d8a8"},
}


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"),
                    reason="the stored hashes are of NumPy's x86-64 baseline loops")
def test_rendered_scenes_match_stored_hashes():
    import sneroadseg

    env = dict(os.environ, NPY_DISABLE_CPU_FEATURES=_ABOVE_BASELINE,
               PYTHONPATH=str(Path(sneroadseg.__file__).resolve().parents[1]))
    out = subprocess.run([sys.executable, "-c", _RENDER], env=env, check=True, capture_output=True, text=True)
    got = json.loads(out.stdout)
    changed = [f"seed {seed} {kind}" for seed in GOLDEN for kind in GOLDEN[seed]
               if got[seed][kind] != GOLDEN[seed][kind]]
    assert not changed, f"rendered scenes differ from the stored hashes: {', '.join(changed)}"
