"""Evaluation on the 127 real KITTI road frames, and the evaluate / bev commands."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
from scipy.ndimage import uniform_filter

from sneroadseg.cli import main
from sneroadseg.io import read_rgb, write_png
from sneroadseg.kitti import (
    Accumulator,
    Calibration,
    KittiRoad,
    bev_lookup,
    decode_gt,
    evaluate_dir,
    read_confidence,
    to_bev,
    write_confidence,
)
from sneroadseg.kitti import reference as ref

BLURS = (3, 15, 61)      # box sizes in pixels
SHIFTS = (2, 8, 32)      # road mask moved down by this many rows
SPACES = ("perspective", "bev")


def _variants(road: np.ndarray) -> dict[str, np.ndarray]:
    perfect = road.astype(np.float32)
    out = {"perfect": (road * 255).astype(np.uint8), "constant": np.full(road.shape, 128, np.uint8)}
    for b in BLURS:
        out[f"blur{b}"] = np.clip(uniform_filter(perfect, size=b, mode="nearest"), 0, 1)
    for s in SHIFTS:
        shifted = np.zeros_like(road)
        shifted[s:] = road[:-s]
        out[f"shift{s}"] = (shifted * 255).astype(np.uint8)
    return out


@pytest.fixture(scope="module")
def real(kitti_root):
    """One pass over the frames: metrics of every variant in both spaces, and the class balance."""
    ds = KittiRoad(kitti_root)
    accs: dict[tuple[str, str, str], Accumulator] = {}
    balance = {sp: {} for sp in SPACES}
    for f in ds.frames:
        rgb = read_rgb(f.gt)
        h, w = rgb.shape[:2]
        lk = bev_lookup(Calibration.from_file(f.calib), (w, h), num_threads=1)
        gts = {"perspective": rgb, "bev": to_bev(rgb, lk, num_threads=1)}
        masks = {sp: decode_gt(g, num_threads=1) for sp, g in gts.items()}
        for sp, (road, valid) in masks.items():   # counted independently of the kernels
            r, v, _ = ref.decode_gt(gts[sp])
            p, n = balance[sp].get(f.category, (0, 0))
            balance[sp][f.category] = (p + int((r & v).sum()), n + int((~r & v).sum()))
        for name, pred in _variants(masks["perspective"][0] & masks["perspective"][1]).items():
            for sp in SPACES:
                road, valid = masks[sp]
                conf = pred if sp == "perspective" else to_bev(pred, lk, num_threads=1)
                acc = accs.setdefault((name, sp, f.category), Accumulator(num_threads=1))
                acc.add(conf, road, valid)
    for name, sp, cat in list(accs):   # urban pools the pixels of the three categories
        accs.setdefault((name, sp, "urban"), Accumulator()).merge(accs[(name, sp, cat)])
    results = {k: a.result() for k, a in accs.items()}
    for sp in SPACES:
        balance[sp]["urban"] = tuple(sum(v[i] for v in balance[sp].values()) for i in range(2))
    return results, balance


CATS = ("um", "umm", "uu", "urban")


def test_perfect_prediction_scores_100(real):
    results, _ = real
    for sp in SPACES:
        for cat in CATS:
            m = results[("perfect", sp, cat)]
            p = m.as_percent()
            assert [round(p[k], 2) for k in ("maxf", "ap", "precision", "recall")] == [100.0] * 4
            assert m.precision == 1.0 and m.recall == 1.0 and m.fpr == 0.0 and m.fnr == 0.0
            assert m.maxf > 1 - 1e-9


def test_constant_prediction_follows_the_class_balance(real):
    results, balance = real
    for sp in SPACES:
        for cat in CATS:
            pos, neg = balance[sp][cat]
            m = results[("constant", sp, cat)]
            assert (m.pos, m.neg) == (pos, neg)
            p = pos / (pos + neg + 1e-10)
            assert abs(m.maxf - 2 * p / (p + 1 + 1e-10)) <= 1e-12
            assert abs(m.ap - p) <= 1e-12
            assert m.recall == 1.0 and m.fpr == 1.0 and m.threshold == 0.0


@pytest.mark.parametrize("kind,levels", [("blur", BLURS), ("shift", SHIFTS)])
def test_degrading_the_ground_truth_lowers_maxf(real, kind, levels):
    results, _ = real
    for sp in SPACES:
        for cat in CATS:
            f = [results[("perfect", sp, cat)].maxf] + [results[(f"{kind}{n}", sp, cat)].maxf
                                                         for n in levels]
            assert all(a > b for a, b in zip(f, f[1:])), (sp, cat, f)
            # badly shifted road can be as bad as calling everything road, never worse
            assert f[-1] >= results[("constant", sp, cat)].maxf


def test_bev_and_perspective_differ_sensibly(real):
    results, balance = real
    for cat in CATS:
        # BEV weights far road (small in the image) more: the road share differs
        (pp, pn), (bp, bn) = balance["perspective"][cat], balance["bev"][cat]
        assert abs(pp / (pp + pn) - bp / (bp + bn)) > 0.01
        for name in ("blur15", "shift8"):
            a, b = results[(name, "perspective", cat)], results[(name, "bev", cat)]
            assert abs(a.maxf - b.maxf) > 1e-4
            assert 0.6 < a.maxf < 1 and 0.6 < b.maxf < 1
    # moving the road mask by rows hurts more in BEV, where a row far away is metres deep
    assert results[("shift8", "bev", "urban")].maxf < results[("shift8", "perspective", "urban")].maxf


# --- the commands, on a small root of real frames (links, nothing copied) ----

FRAMES = ("um_000000", "umm_000000", "uu_000000")


@pytest.fixture()
def small_root(kitti_root, tmp_path):
    root = tmp_path / "kitti"
    for sub in ("gt_image_2", "calib", "image_2"):
        (root / "training" / sub).mkdir(parents=True)
    for name in FRAMES:
        cat, idx = name.split("_")
        for sub, stem, ext in (("gt_image_2", f"{cat}_road_{idx}", ".png"),
                               ("calib", name, ".txt"), ("image_2", name, ".png")):
            os.symlink(kitti_root / "training" / sub / f"{stem}{ext}",
                       root / "training" / sub / f"{stem}{ext}")
    pred = tmp_path / "pred"
    for name in FRAMES:
        cat, idx = name.split("_")
        road, valid = decode_gt(read_rgb(root / f"training/gt_image_2/{cat}_road_{idx}.png"))
        write_confidence(pred / f"{cat}_road_{idx}.png",
                         np.clip(uniform_filter((road & valid).astype(np.float32), 9), 0, 1))
    return root, pred


def _run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_evaluate_command(small_root, tmp_path, capsys):
    root, pred = small_root
    js, plot = tmp_path / "out/r.json", tmp_path / "out/pr.png"
    code, out, err = _run(capsys, "evaluate", "--pred", str(pred), "--kitti", str(root),
                          "--json", str(js), "--plot", str(plot), "--quiet")
    assert code == 0, err
    lines = out.splitlines()
    assert lines[1].split() == ["category", "MaxF", "AP", "PRE", "REC", "FPR", "FNR"]
    assert [ln.split()[0] for ln in lines[2:]] == ["um_road", "umm_road", "uu_road", "urban_road"]
    data = json.loads(js.read_text())
    want = evaluate_dir(pred, root)
    for cat, m in want.items():
        assert data["categories"][cat]["maxf"] == m.maxf
        assert f"{100 * m.maxf:.2f}" in out
    assert data["space"] == "bev" and plot.stat().st_size > 1000
    persp = evaluate_dir(pred, root, space="perspective")
    assert persp["urban_road"].maxf != want["urban_road"].maxf


def test_bev_command_and_evaluating_bev_maps(small_root, tmp_path, capsys):
    root, pred = small_root
    out_dir = tmp_path / "bev"
    code, out, err = _run(capsys, "bev", "--kitti", str(root), "--pred", str(pred),
                          "--out", str(out_dir), "--quiet")
    assert code == 0, err
    files = sorted(p.name for p in out_dir.iterdir())
    assert files == ["um_road_000000.png", "umm_road_000000.png", "uu_road_000000.png"]
    bev = read_confidence(out_dir / files[0])
    assert bev.shape == (800, 400)
    calib = Calibration.from_file(root / "training/calib/um_000000.txt")
    np.testing.assert_array_equal(bev, to_bev(read_confidence(pred / files[0]), calib))
    # BEV maps evaluate like their perspective originals
    a, b = evaluate_dir(out_dir, root), evaluate_dir(pred, root)
    assert a["urban_road"].maxf == b["urban_road"].maxf
    single = tmp_path / "one.png"
    code, _, err = _run(capsys, "bev", "--calib", str(root / "training/calib/um_000000.txt"),
                        "--pred", str(pred / files[0]), "--out", str(single))
    assert code == 0, err
    np.testing.assert_array_equal(read_confidence(single), bev)


def test_image_style_names_are_accepted(small_root, tmp_path):
    root, pred = small_root
    renamed = tmp_path / "renamed"
    renamed.mkdir()
    for p in pred.iterdir():
        (renamed / p.name.replace("_road_", "_")).write_bytes(p.read_bytes())
    assert evaluate_dir(renamed, root)["urban_road"].maxf == evaluate_dir(pred, root)["urban_road"].maxf


def _assert_error(capsys, tmp_path, *argv, match):
    js, plot = tmp_path / "e/r.json", tmp_path / "e/pr.png"
    code, out, err = _run(capsys, *argv, "--json", str(js), "--plot", str(plot), "--quiet")
    assert code == 2 and match in err, err
    assert not js.exists() and not plot.exists()
    return err


def test_bad_inputs(small_root, tmp_path, capsys):
    root, pred = small_root
    base = ("evaluate", "--kitti", str(root), "--pred")
    # missing predictions: listed
    gone = tmp_path / "gone"
    gone.mkdir()
    (gone / "um_road_000000.png").write_bytes((pred / "um_road_000000.png").read_bytes())
    err = _assert_error(capsys, tmp_path, *base, str(gone), match="2 prediction file(s) missing")
    assert "umm_road_000000.png" in err and "uu_road_000000.png" in err
    # empty folder
    empty = tmp_path / "empty"
    empty.mkdir()
    _assert_error(capsys, tmp_path, *base, str(empty), match="no PNG confidence maps")
    # wrong size: the file and both sizes
    wrong = tmp_path / "wrong"
    wrong.mkdir()
    for p in pred.iterdir():
        (wrong / p.name).write_bytes(p.read_bytes())
    write_png(wrong / "uu_road_000000.png", np.zeros((100, 200), np.uint8))
    err = _assert_error(capsys, tmp_path, *base, str(wrong), match="uu_road_000000.png")
    assert "200 x 100" in err and "1242 x 375" in err
    # colour outside the four KITTI ones
    gt = root / "training/gt_image_2/um_road_000000.png"
    rgb = read_rgb(gt).copy()
    rgb[200, 600] = (10, 200, 30)
    gt.unlink()
    write_png(gt, rgb)
    err = _assert_error(capsys, tmp_path, *base, str(pred), match="um_road_000000.png")
    assert "(row 200, col 600)" in err and "(10, 200, 30)" in err


def test_bad_calib_files(small_root, tmp_path, capsys):
    root, pred = small_root
    calib = root / "training/calib/umm_000000.txt"
    text = calib.read_text().splitlines()
    calib.unlink()
    calib.write_text("\n".join(text[:3] + ["P3 1 2 3"] + text[4:]) + "\n")
    _assert_error(capsys, tmp_path, "evaluate", "--kitti", str(root), "--pred", str(pred),
                  match=f"{calib}:4: malformed line")
    calib.write_text("\n".join(t for t in text if not t.startswith("Tr_cam_to_road")) + "\n")
    _assert_error(capsys, tmp_path, "evaluate", "--kitti", str(root), "--pred", str(pred),
                  match=f"{calib}: calibration has no Tr_cam_to_road")
    # perspective evaluation does not need the road geometry
    assert main(["evaluate", "--kitti", str(root), "--pred", str(pred), "--space", "perspective",
                 "--quiet"]) == 0
    out = tmp_path / "bevout"
    code, _, err = _run(capsys, "bev", "--kitti", str(root), "--pred", str(pred), "--out", str(out))
    assert code == 2 and "Tr_cam_to_road" in err and not out.exists()


def test_bev_command_checks_sizes_before_writing(small_root, tmp_path, capsys):
    root, pred = small_root
    write_png(pred / "uu_road_000000.png", np.zeros((100, 200), np.uint8))
    out = tmp_path / "bevout"
    code, _, err = _run(capsys, "bev", "--kitti", str(root), "--pred", str(pred), "--out", str(out))
    assert code == 2 and "uu_road_000000.png: prediction is 200 x 100" in err and "1242 x 375" in err
    assert not out.exists()
    code, _, err = _run(capsys, "bev", "--calib", str(root / "training/calib/um_000000.txt"),
                        "--pred", str(pred), "--out", str(out / "x.png"))
    assert code == 2 and "give one PNG, not a folder" in err
