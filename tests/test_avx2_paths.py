"""The hand-written AVX2 and AVX-512 paths (BEV projection, LiDAR
rasterisation, the inverse-depth fit's window sums, the SNE+ row) give the
same bits as the plain code.

Each side runs in a fresh interpreter: SNEROADSEG_NO_AVX2=1 turns the AVX2
(and AVX-512) paths off when the module loads, SNEROADSEG_NO_AVX512=1 the
AVX-512 ones only. On a CPU without AVX2 both runs take the plain path and
the test still holds; the AVX-512 comparison runs only where the CPU has
AVX-512F.
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

SCRIPT = r'''
import hashlib, numpy as np
from sneroadseg import _core
from sneroadseg.depth import densify
h = hashlib.sha256()
rng = np.random.default_rng(0)
base = np.array([[721.5, 609.6, -120.9], [-11.1, 177.7, 1101.1], [-7e-5, 1.0, -0.29]])
cases = [(base * (1 + 0.05 * rng.standard_normal((3, 3))), 1242, 375) for _ in range(4)]
cases += [(np.array([[20.0, 0, 209.5], [0, 20, -100.5], [0, 0, 1]]), 420, 820),
          (np.array([[20.0, 26, 0], [0, 15, 20], [0, 1, 0]]), 1, 12)]
for tr, w, hgt in cases:
    h.update(_core.kitti_bev_lookup(tr, w, hgt, 1).tobytes())
    rgb = np.zeros((hgt, w, 3), np.uint8); rgb[..., 0] = 255
    rgb[..., 2] = rng.integers(0, 2, (hgt, w)) * 255
    conf = rng.integers(0, 256, (hgt, w)).astype(np.uint8)
    for a in _core.kitti_gt_counts(conf, rgb, tr33=tr, num_threads=1)[:2]:
        h.update(np.asarray(a).tobytes())
shape = (120, 400)
u, v = rng.uniform(-10, 410, 9000), rng.uniform(20, 130, 9000)
z = 2000.0 / (v + 60.0) + 0.5 * np.sin(u / 17.0) + rng.normal(0, 0.1, u.size)
for threads in (1, 2):
    h.update(densify(u, v, z, shape, num_threads=threads).tobytes())
from sneroadseg.normals import estimate_normals
d = 3.0 + 0.4 * np.sin(np.arange(150 * 263).reshape(150, 263) / 37.0) + rng.normal(0, 0.01, (150, 263))
d[rng.random(d.shape) < 0.1] = 0
for r in (1, 2, 10):
    h.update(estimate_normals(d, (200.0, 200.0, 130.0, 70.0), "inverse_depth_fit", radius=r).tobytes())
# SNE+ (float32: the SIMD row) on widths that end mid-vector, with holes, NaN,
# inf, tiny and huge depths, empty rows and runs (skipped by the SIMD row).
d32 = d.astype(np.float32)
d32[:20] = 0
d32[30:40, 17:50] = 0
d32[50, 60:70] = np.nan
d32[51, 60:70] = np.inf
d32[52, 60:64] = 1e-30
d32[53, 60:64] = 3e38
for w in (263, 262, 257, 17, 9, 1):
    for r in (1, 2, 4):
        for k in ("central", "sobel", "scharr"):
            h.update(estimate_normals(d32[:, :w], (200.0, 200.0, 130.0, 70.0), "sne_plus", k, r).tobytes())
# The inverse-depth fit on the same depth (its radius-1 windows' direct sums
# drop terms that the plain code adds: the same bits for any depth), float32
# and float64, widths that end mid-vector.
for dd in (d32, d32.astype(np.float64) * 1e-140, d32.astype(np.float64) * 1e140):
    for w in (263, 258, 13, 6):
        for r in (1, 3):
            h.update(estimate_normals(dd[:, :w], (200.0, 200.0, 130.0, 70.0), "inverse_depth_fit",
                                      radius=r).tobytes())
print(h.hexdigest())
'''


def _digest(off: str | None) -> str:
    env = dict(os.environ)
    env.pop("SNEROADSEG_NO_AVX2", None)
    env.pop("SNEROADSEG_NO_AVX512", None)
    if off:
        env[off] = "1"
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, check=True, capture_output=True, text=True)
    return out.stdout.strip()


def _cpu_flags() -> set[str]:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def test_avx2_paths_match_the_plain_code():
    fast, plain = _digest("SNEROADSEG_NO_AVX512"), _digest("SNEROADSEG_NO_AVX2")
    assert len(fast) == 64 and fast == plain


def test_avx512_paths_match_the_plain_code():
    if "avx512f" not in _cpu_flags():
        pytest.skip("this CPU has no AVX-512F: the AVX-512 paths cannot run here")
    assert _digest(None) == _digest("SNEROADSEG_NO_AVX2")
