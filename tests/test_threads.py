"""The threading model of the C++ kernels (cpp/workers.hpp).

Every kernel shares fixed jobs with process-wide helper threads. These tests
hold, for every kernel:

- a child made by ``os.fork()`` after the parent used the kernel on several
  threads returns (within a timeout: a hang fails the test instead of hanging
  the suite) exactly the one-thread result, with the default thread count
  and with an explicit one (the child then starts helpers of its own);
- the result is bit-identical for 1, 2, 3 and 8 threads and the default;
- calls from several Python threads at once give the same bits.
"""
from __future__ import annotations

import hashlib
import os
import select
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from sneroadseg import _core
from sneroadseg.depth import densify

RNG = np.random.default_rng(15)

# A road-like depth map with a wall, noise and holes; float32 and float64.
_v, _u = np.mgrid[0:200, 0:300].astype(np.float64)
_DEPTH64 = 1500.0 / (_v + 40.0) + 0.3 * np.sin(_u / 23.0) + RNG.normal(0.0, 0.01, _v.shape)
_DEPTH64[40:90, 120:170] = 4.0
_DEPTH64[RNG.random(_v.shape) < 0.05] = 0.0
DEPTH32 = _DEPTH64.astype(np.float32)
DEPTH64 = _DEPTH64
K = (250.0, 250.0, 149.5, 60.0)

# A KITTI-like frame: 1242 x 375, its BEV homography, GT colours, confidences.
W, H = 1242, 375
TR33 = np.array([[721.5, 609.6, -120.9], [-11.1, 177.7, 1101.1], [-7e-5, 1.0, -0.29]])
GT = np.zeros((H, W, 3), np.uint8)
GT[..., 0] = 255
GT[..., 2] = (RNG.random((H, W)) < 0.4) * 255
GT[: H // 3, :, 0] = RNG.integers(0, 2, (H // 3, W)) * 255  # some pixels not evaluated
CONF_U8 = RNG.integers(0, 256, (H, W)).astype(np.uint8)
CONF_F32 = RNG.random((H, W)).astype(np.float32)
ROAD = (GT[..., 2] > 0).astype(np.uint8)
VALID = (GT[..., 0] > 0).astype(np.uint8)
LOOKUP = _core.kitti_bev_lookup(TR33, W, H, 1)

# Scattered LiDAR-like points for the densifier (enough for its two-thread split).
_n = 20000
PU, PV = RNG.uniform(-5, 405, _n), RNG.uniform(30, 130, _n)
PZ = 2000.0 / (PV + 60.0) + 0.5 * np.sin(PU / 17.0)


def _bytes(*arrays) -> bytes:
    return b"".join(np.ascontiguousarray(np.asarray(a)).tobytes() for a in arrays)


def _normals(method: str, depth: np.ndarray, radius: int = 1, kernel: str = "central"):
    return lambda t: _bytes(_core.estimate_normals(depth, K, method, kernel, radius, t))


KERNELS = {
    "sne_plus": _normals("sne_plus", DEPTH32),
    "sne_plus_float64_r3_sobel": _normals("sne_plus", DEPTH64, 3, "sobel"),
    "sne": _normals("sne", DEPTH32),
    "three_f2n_mean": _normals("three_f2n_mean", DEPTH32),
    "three_f2n_median": _normals("three_f2n_median", DEPTH32),
    "plane_pca": _normals("plane_pca", DEPTH32),
    "inverse_depth_fit_r1": _normals("inverse_depth_fit", DEPTH32, 1),
    "inverse_depth_fit_r5": _normals("inverse_depth_fit", DEPTH32, 5),
    "kitti_bev_lookup": lambda t: _bytes(_core.kitti_bev_lookup(TR33, W, H, t)),
    "kitti_bev_gather": lambda t: _bytes(_core.kitti_bev_gather(GT, LOOKUP, t),
                                         _core.kitti_bev_gather(CONF_F32, LOOKUP, t)),
    "kitti_decode_gt": lambda t: _bytes(*_core.kitti_decode_gt(GT, t)),
    "kitti_frame_counts": lambda t: _bytes(*_core.kitti_frame_counts(CONF_U8, ROAD, VALID, t),
                                           *_core.kitti_frame_counts(CONF_F32, ROAD, None, t)),
    "kitti_gt_counts": lambda t: _bytes(
        *_core.kitti_gt_counts(CONF_U8, GT, num_threads=t),
        *_core.kitti_gt_counts(CONF_F32, GT, num_threads=t),
        *_core.kitti_gt_counts(CONF_U8, GT, lookup=LOOKUP, num_threads=t),
        *_core.kitti_gt_counts(CONF_F32, GT, tr33=TR33, num_threads=t)),
    "densify": lambda t: _bytes(densify(PU, PV, PZ, (160, 400), num_threads=t),
                                densify(PU, PV, PZ, (160, 400), "nearest", num_threads=t)),
}

_SERIAL: dict[str, bytes] = {}


def serial(name: str) -> bytes:
    if name not in _SERIAL:
        _SERIAL[name] = KERNELS[name](1)
    return _SERIAL[name]


def _in_forked_child(fn, timeout_s: float = 60.0) -> bytes:
    """fn() in a child made by os.fork(); its bytes come back through a pipe.
    A child that has not answered within timeout_s is killed and the test fails."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never return into pytest
        code = 0
        try:
            os.close(r)
            data = fn()
            os.write(w, hashlib.sha256(data).hexdigest().encode())
        except BaseException:  # noqa: BLE001 - report any failure as an exit status
            code = 1
        finally:
            os._exit(code)
    os.close(w)
    try:
        deadline = time.monotonic() + timeout_s
        out = b""
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                os.kill(pid, 9)
                os.waitpid(pid, 0)
                pytest.fail(f"the forked child did not return within {timeout_s:.0f} s (hung)")
            ready, _, _ = select.select([r], [], [], left)
            if ready:
                chunk = os.read(r, 4096)
                if not chunk:
                    break
                out += chunk
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0, "the forked child failed"
        return out
    finally:
        os.close(r)


@pytest.mark.parametrize("name", sorted(KERNELS))
def test_forked_child_returns_the_serial_result(name):
    fn = KERNELS[name]
    want = hashlib.sha256(serial(name)).hexdigest().encode()
    # The parent runs the kernel with the default and with several threads,
    # so its helpers exist (and may be mid-wait) when it forks.
    assert fn(0) == serial(name)
    assert fn(4) == serial(name)
    assert _in_forked_child(lambda: fn(0)) == want
    assert _in_forked_child(lambda: fn(3) + fn(0)) == hashlib.sha256(serial(name) * 2).hexdigest().encode()


@pytest.mark.parametrize("name", sorted(KERNELS))
def test_bits_do_not_depend_on_the_thread_count(name):
    fn = KERNELS[name]
    for t in (2, 3, 8, 0):
        assert fn(t) == serial(name), f"{name}: {t} threads differ from 1"


@pytest.mark.parametrize("name", ["sne_plus", "inverse_depth_fit_r5", "kitti_gt_counts", "densify"])
def test_concurrent_calls_from_python_threads(name):
    fn = KERNELS[name]
    want = serial(name)
    counts = [0, 2, 3, 1, 0, 8] * 2
    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(fn, counts))
    assert all(r == want for r in results)


_PROBE = "from sneroadseg import _core; print(_core.max_threads())"


def _child_env() -> dict[str, str]:
    """The environment without thread-count variables, importing the package the tests import."""
    import sneroadseg

    env = {k: v for k, v in os.environ.items() if k not in ("SNEROADSEG_NUM_THREADS", "OMP_NUM_THREADS")}
    env["PYTHONPATH"] = str(Path(sneroadseg.__file__).resolve().parents[1])
    return env


def _max_threads(env_extra: dict[str, str]) -> int:
    env = _child_env()
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, check=True, capture_output=True, text=True)
    return int(out.stdout)


def test_default_thread_count():
    cpus = len(os.sched_getaffinity(0))
    assert _max_threads({}) == min(cpus, 8)
    assert _max_threads({"OMP_NUM_THREADS": "5"}) == 5
    assert _max_threads({"OMP_NUM_THREADS": "3,2"}) == 3
    assert _max_threads({"SNEROADSEG_NUM_THREADS": "2", "OMP_NUM_THREADS": "5"}) == 2
    assert _max_threads({"SNEROADSEG_NUM_THREADS": "junk"}) == min(cpus, 8)


def test_default_is_one_thread_in_a_forked_child():
    # Worker processes (multiprocessing, DataLoader) would otherwise each start a full set of helpers.
    if os.environ.get("SNEROADSEG_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS"):
        pytest.skip("a thread-count variable is set for this run")
    assert _in_forked_child(lambda: str(_core.max_threads()).encode()) == hashlib.sha256(b"1").hexdigest().encode()


def test_default_thread_count_follows_the_affinity_mask():
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("one CPU only: no smaller mask to set")
    cpu = min(os.sched_getaffinity(0))
    code = f"import os; os.sched_setaffinity(0, {{{cpu}}}); {_PROBE}"
    out = subprocess.run([sys.executable, "-c", code], env=_child_env(), check=True, capture_output=True, text=True)
    assert int(out.stdout) == 1


_ALL_COUNTS = r'''
import test_threads as t
from sneroadseg import _core
out = []
for name in sorted(t.KERNELS):
    fn = t.KERNELS[name]
    ok = all(fn(n) == t.serial(name) for n in (2, 3, 8, 0) for _ in range(3))
    out.append(f"{name}:{ok}")
print(" ".join(out))
'''


def test_bits_with_helpers_always_sharing():
    # Helpers rest when they cost more than they save, which on a loaded machine
    # could leave the shared path untested: SNEROADSEG_HELPERS_ALWAYS=1 keeps them on.
    import sneroadseg

    # The package the tests import (the installed one in CI, python/ in a dev tree), and this file.
    path = os.pathsep.join([str(Path(sneroadseg.__file__).resolve().parents[1]), str(Path(__file__).parent)])
    env = dict(os.environ, SNEROADSEG_HELPERS_ALWAYS="1", PYTHONPATH=path)
    env.pop("SNEROADSEG_NUM_THREADS", None)
    env.pop("OMP_NUM_THREADS", None)
    out = subprocess.run([sys.executable, "-c", _ALL_COUNTS], env=env, check=True, capture_output=True, text=True)
    results = dict(item.split(":") for item in out.stdout.split())
    assert set(results) == set(KERNELS)
    assert all(v == "True" for v in results.values()), results
