"""Threshold counts and metrics: C++ vs the NumPy reference vs the benchmark's formulas."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sneroadseg import _core
from sneroadseg.kitti import Accumulator, compute_metrics, format_table
from sneroadseg.kitti import reference as ref

FIELDS = ("maxf", "ap", "precision", "recall", "fpr", "fnr", "accuracy")


def devkit_counts(conf_u8, road, valid):
    """Counts the way the benchmark's own script makes them: float32 p, np.histogram
    with edges [-inf, k/255 ..., inf], cumulative sums. Written here independently."""
    p = conf_u8.astype(np.float32) / np.float32(255)
    thresh = np.arange(256) / 255.0
    edges = np.concatenate(([-np.inf], thresh, [np.inf]))
    fn = np.cumsum(np.histogram(p[road & valid], bins=edges)[0])[:256]
    fp = np.cumsum(np.histogram(p[~road & valid], bins=edges)[0][::-1])[::-1][1:257]
    return fn, fp, int((road & valid).sum()), int((~road & valid).sum())


@st.composite
def frames(draw):
    h = draw(st.integers(1, 12))
    w = draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    kind = draw(st.sampled_from(["u8", "f32", "f64", "f32_ties"]))
    if kind == "u8":
        conf = rng.integers(0, 256, (h, w), dtype=np.uint8)
    elif kind == "f32_ties":  # values exactly on and just below thresholds
        k = rng.integers(0, 256, (h, w))
        t = k / 255.0
        conf = np.where(rng.random((h, w)) < 0.5, t, np.nextafter(t, -1).clip(0)).astype(np.float64)
    else:
        conf = rng.random((h, w)).astype(np.float32 if kind == "f32" else np.float64)
        conf[rng.random((h, w)) < 0.1] = 0.0
        conf[rng.random((h, w)) < 0.1] = 1.0
    mode = draw(st.sampled_from(["random", "all_road", "no_road", "all_valid", "none_valid"]))
    road = rng.random((h, w)) < 0.5
    valid = rng.random((h, w)) < 0.8
    if mode == "all_road":
        road[:] = True
    elif mode == "no_road":
        road[:] = False
    elif mode == "all_valid":
        valid[:] = True
    elif mode == "none_valid":
        valid[:] = False
    return conf, road, valid


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames())
def test_counts_parity(frame):
    conf, road, valid = frame
    got = _core.kitti_frame_counts(conf, road, valid, 0)
    want = ref.frame_counts(conf, road, valid)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert got[2:] == want[2:]
    # one thread and many give the same integers
    one = _core.kitti_frame_counts(conf, road, valid, 1)
    np.testing.assert_array_equal(one[0], got[0])
    np.testing.assert_array_equal(one[1], got[1])


@settings(max_examples=300, deadline=None)
@given(frames())
def test_metrics_parity(frame):
    conf, road, valid = frame
    fn, fp, pos, neg = ref.frame_counts(conf, road, valid)
    if pos == 0:
        with pytest.raises(ValueError, match="no road"):
            _core.kitti_metrics(fn, fp, pos, neg)
        with pytest.raises(ValueError, match="no road"):
            ref.metrics(fn, fp, pos, neg)
        return
    got = _core.kitti_metrics(fn, fp, pos, neg)
    want = ref.metrics(fn, fp, pos, neg)
    for key in FIELDS:
        if neg == 0 and key == "fpr":
            assert np.isnan(got[key]) and np.isnan(want[key])
        else:
            assert abs(got[key] - want[key]) <= 1e-12, key
    assert got["threshold_index"] == want["threshold_index"]
    for key in ("precision_curve", "recall_curve", "f_curve"):
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=1e-12)


def test_uint8_counts_match_the_benchmark_script():
    rng = np.random.default_rng(3)
    conf = rng.integers(0, 256, (50, 70), dtype=np.uint8)
    road = rng.random((50, 70)) < 0.4
    valid = rng.random((50, 70)) < 0.9
    got = _core.kitti_frame_counts(conf, road, valid)
    want = devkit_counts(conf, road, valid)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert got[2:] == want[2:]
    # and a float32 map made as the benchmark makes it (v / 255 in float32) counts the same
    p32 = conf.astype(np.float32) / np.float32(255)
    got32 = _core.kitti_frame_counts(p32, road, valid)
    np.testing.assert_array_equal(got32[0], got[0])
    np.testing.assert_array_equal(got32[1], got[1])


def test_float_bins_are_exact_at_thresholds():
    k = np.arange(256)
    t = k / 255.0
    below = np.nextafter(t, -np.inf).clip(0)
    road = np.ones(256, bool)
    # on the threshold: reaches t_k, so it is not a false negative at k
    fn_on = _core.kitti_frame_counts(t, road)[0]
    np.testing.assert_array_equal(fn_on, k)                  # values < t_k: exactly k of them
    fn_below = _core.kitti_frame_counts(below, road)[0]
    np.testing.assert_array_equal(fn_below[1:], k[1:] + 1)   # p just below t_k misses t_k
    np.testing.assert_array_equal(ref.confidence_bins(t), k)


def test_bad_confidence_values_raise():
    road = np.ones((2, 2), bool)
    for bad in (np.nan, -0.01, 1.0001, np.inf):
        conf = np.full((2, 2), 0.5)
        conf[1, 1] = bad
        with pytest.raises(ValueError, match="confidence must be finite and in"):
            _core.kitti_frame_counts(conf, road)
    with pytest.raises(ValueError, match="confidence must be uint8, float32 or float64"):
        _core.kitti_frame_counts(np.zeros((2, 2), np.int32), road)
    with pytest.raises(ValueError, match="road must have the confidence's shape"):
        _core.kitti_frame_counts(np.zeros((2, 3), np.uint8), road)
    with pytest.raises(ValueError, match="valid must be bool or uint8"):
        _core.kitti_frame_counts(np.zeros((2, 2), np.uint8), road, np.ones((2, 2), np.float32))


def test_inconsistent_counts_are_rejected():
    fn = np.zeros(256, np.int64)
    fp = np.zeros(256, np.int64)
    with pytest.raises(ValueError, match="fn\\[3\\]"):
        bad = fn.copy(); bad[3] = 11
        _core.kitti_metrics(bad, fp, 10, 5)
    with pytest.raises(ValueError, match="monotone"):
        bad = fn.copy(); bad[3] = 2
        _core.kitti_metrics(bad, fp, 10, 5)
    with pytest.raises(ValueError, match="shape"):
        _core.kitti_metrics(fn[:10], fp, 10, 5)


def test_reduce_counts_parity():
    rng = np.random.default_rng(0)
    per = [ref.frame_counts(rng.integers(0, 256, 40, dtype=np.uint8), rng.random(40) < 0.5,
                            rng.random(40) < 0.9) for _ in range(7)]
    fn, fp, pos, neg = (np.array([p[i] for p in per]) for i in range(4))
    got = _core.kitti_reduce_counts(fn, fp, pos, neg)
    want = ref.reduce_counts(fn, fp, pos, neg)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert got[2:] == want[2:]
    with pytest.raises(ValueError, match="fp must be F x 256"):
        _core.kitti_reduce_counts(fn, fp[:3], pos, neg)


def test_accumulator_pools_pixels_not_frames():
    rng = np.random.default_rng(1)
    a, b = Accumulator(), Accumulator()
    confs = [rng.random((8, 9)) for _ in range(3)]
    roads = [rng.random((8, 9)) < 0.5 for _ in range(3)]
    for c, r in zip(confs, roads):
        a.add(c, r)
    b.add(np.stack(confs), np.stack(roads))   # one batch N x H x W = the same pixels
    assert a.result().maxf == b.result().maxf
    np.testing.assert_array_equal(a.fn, b.fn)
    assert a.frames == 3 and b.frames == 1


def test_edge_cases():
    acc = Accumulator()
    acc.add(np.zeros((3, 3), np.uint8), np.zeros((3, 3), bool))
    with pytest.raises(ValueError, match="no road pixels"):
        acc.result()
    acc = Accumulator()
    acc.add(np.full((3, 3), 200, np.uint8), np.ones((3, 3), bool))
    with pytest.warns(RuntimeWarning, match="FPR is undefined"):
        m = acc.result()
    assert np.isnan(m.fpr) and m.recall == 1.0 and m.precision == 1.0
    assert m.threshold_index == 0
    acc = Accumulator()
    acc.add(np.full((3, 3), 200, np.uint8), np.ones((3, 3), bool), np.zeros((3, 3), bool))
    with pytest.raises(ValueError, match="no road pixels"):
        acc.result()


def test_constant_prediction_closed_form():
    rng = np.random.default_rng(5)
    road = rng.random((30, 40)) < 0.3
    pos, neg = int(road.sum()), int((~road).sum())
    for v in (0, 1, 128, 255):
        acc = Accumulator()
        acc.add(np.full(road.shape, v, np.uint8), road)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            m = acc.result()
        p = pos / (pos + neg + 1e-10)
        assert abs(m.maxf - 2 * p / (p + 1 + 1e-10)) <= 1e-12
        assert abs(m.ap - p) <= 1e-12
        assert m.precision == pos / (pos + neg) and m.recall == 1.0
        assert m.fpr == 1.0 and m.fnr == 0.0 and m.threshold == 0.0
        assert len(m.recall_curve) == v + 1          # thresholds above v detect nothing: dropped


def test_ap_levels_and_best_threshold_follow_the_benchmark():
    rng = np.random.default_rng(11)
    conf = rng.integers(0, 256, 4000, dtype=np.uint8)
    road = rng.random(4000) < conf / 300.0
    fn, fp, pos, neg = devkit_counts(conf, road, np.ones(4000, bool))
    m = compute_metrics(fn, fp, pos, neg)
    # The benchmark's loop, written out: arange levels, first argmax.
    tp = pos - fn.astype(np.float64)
    r = tp / float(pos)
    p = tp / (tp + fp + 1e-10)
    keep = ~((r == 0) & (p == 0))
    r, p = r[keep], p[keep]
    ap = sum(max(p[r >= lv]) for lv in np.arange(0, 1.1, 0.1)) / 11
    f = 2 * (p * r) / (p + r + 1e-10)
    assert abs(m.ap - ap) <= 1e-12 and abs(m.maxf - f.max()) <= 1e-12
    assert m.threshold_index == int(np.argmax(f))


def test_table_format():
    acc = Accumulator()
    acc.add(np.array([255, 255, 0, 128], np.uint8), np.array([True, True, False, False]))
    text = format_table({"um_road": acc.result()})
    header, row = text.splitlines()
    assert header.split() == ["category", "MaxF", "AP", "PRE", "REC", "FPR", "FNR"]
    assert row.split() == ["um_road", "100.00", "100.00", "100.00", "100.00", "0.00", "0.00"]
