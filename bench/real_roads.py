"""RoadSeg+ on real KITTI roads: training recipes run on this CPU, scored on real frames side by side.

The real test set is never trained on:

* the three real RGB-D frames, uu_000000 and uu_000001 (KITTI's ``depth_u16``)
  and um_000000 (its Velodyne scan densified as ``sneroadseg depth`` does),
  with normals from their real depth;
* the held-out real RGB-only frames: every 4th of the other training frames
  in name order (31 of 124), with zero normals (no depth).

The other 93 real frames may join training as RGB-only samples. Recipes,
cumulative, same seed, scenes and time budget each:

    demo     synthetic scenes with exact depth, basic augmentation (the demo's recipe)
    lidar    + sensor-realistic synthetic depth (the simulated scans, densified)
    real     + the 93 real RGB-only frames, normals dropped on half the synthetic samples
    camera   + the 'camera' augmentation (white balance, sensor noise, blur)

and the pretrained recipe (``--backbone``, default efficientnet_lite0; also
efficientnet_lite0_dilated and efficientnet_lite2_dilated, whose level 3
holds stages 1-5), on the same seed
and budget:

    imagenet   ImageNet-initialised encoders (input normalised by ImageNet's
               statistics), AdamW with the encoders at --encoder-lr and the
               decoder at --lr, a cosine schedule, batch --batch-size; 81 real
               RGB-only frames and the synthetic scenes (the only samples with
               normals, which train the normal stream; real frames skip it);
               best.pt chosen on 12 real frames (real_validation_split), or
               with --select synthetic on the synthetic validation scenes
    scratch    the same from random weights (what ImageNet is worth)
    rgb_only   the imagenet recipe with every sample's normals zeroed, so the
               normal stream never trains: the RGB-only network of the same
               encoder, recipe and budget (what the fusion is measured against)

For each recipe and level it prints MaxF and AP in perspective and in the
benchmark's bird's-eye view on both test sets, and writes the predicted
confidence maps and TP/FP/FN overlays of the RGB-D frames (level 3, at the
MaxF threshold) to ``OUT/<recipe>/``.

    PYTHONPATH=python .venv/bin/python bench/real_roads.py [--minutes 8] [--recipes demo,lidar,real,camera]
        [--epochs N] [--train 40] [--val 12] [--size 320x96] [--normals sne_plus:1] [--real-appearance P] [--zoom Z] [--paved-verges P] [--lidar-range-noise 0.02]
        [--kitti ../shared/data/kitti_road] [--out bench/out/real_roads] [--tta none,flip,normals,flip+normals]
    PYTHONPATH=python .venv/bin/python bench/real_roads.py --score bench/out/real_roads/camera/model/best.pt [--tta ...]

``--tta`` adds a table of the level-3 MaxF of ``best.pt`` and ``last.pt``
under each test-time augmentation (:mod:`sneroadseg.model.tta`); ``--score``
prints that table for existing checkpoints without training (``--size`` and
``--normals`` must match how they were trained).
"""
from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RECIPES = ("demo", "lidar", "real", "camera", "imagenet", "scratch", "rgb_only")
PRETRAINED_RECIPES = ("imagenet", "scratch", "rgb_only")


def synthetic_sets(out: Path, n_train: int, n_val: int, size: tuple[int, int], seed: int, depth: str,
                   range_noise: float = 0.02, paved: float = 0.0):
    from sneroadseg.synth import SceneConfig, write_dataset

    cfg = SceneConfig(size=size, depth_noise="lidar" if depth == "lidar" else "none", lidar_range_noise=range_noise,
                      paved_verges=paved)
    if depth == "lidar" and range_noise != 0.02:
        depth = f"lidar_{range_noise:g}m"
    if paved:
        depth += f"_paved{paved:g}"
    tr, va = out / f"synth_{depth}" / "train", out / f"synth_{depth}" / "val"
    for root, n, s in ((tr, n_train, seed), (va, n_val, seed + 1_000_003)):
        if not (root / "training" / "scenes.json").is_file():
            write_dataset(root, n, s, cfg, split="training", progress=False, overwrite=True)
            shutil.rmtree(root / "training" / "normal_gt", ignore_errors=True)
    return tr, va


def pretrained_config(recipe: str, args, kitti: Path, real_train: list[str], run: Path):
    """The TrainConfig of a recipe of PRETRAINED_RECIPES."""
    from sneroadseg.workflows.real import real_validation_split
    from sneroadseg.workflows.train import TrainConfig

    tr, va = synthetic_sets(args.out, args.train, args.val, args.render_size, args.seed, "lidar",
                            args.lidar_range_noise, args.paved_verges)
    fit, pick = real_validation_split(real_train)
    # --select synthetic: best.pt by the synthetic validation scenes (the from-scratch recipes' rule);
    # the 12 real validation frames then stay out of training too, so only the choice differs.
    val: dict = (dict(val=str(kitti), val_frames=pick, val_rgb_only=True) if args.select == "real"
                 else dict(val=str(va)))
    epochs, limit = (args.epochs, None) if args.epochs else (args.max_epochs, 60 * args.minutes)
    return TrainConfig(
        data=str(tr), **val, rgb_data=str(kitti), rgb_frames=fit,
        backbone=args.backbone, pretrained=None if recipe == "scratch" else "imagenet", normalize="imagenet",
        normal_dropout=1.0 if recipe == "rgb_only" else 0.0,
        size=args.size, levels=args.levels, epochs=epochs, batch_size=args.batch_size, optimizer="adamw",
        schedule="cosine", lr=args.lr, encoder_lr=args.encoder_lr, weight_decay=1e-4, patience=None,
        out=str(run), seed=args.seed, device="cpu", in_memory=True, num_threads="auto", progress=False,
        time_limit_s=limit, time_limit_ahead=limit is not None, missing_normals="skip", zoom=args.zoom,
        appearance="camera", normal_method=args.normals.method, normal_radius=args.normals.radius)


def run_name(recipe: str, args) -> str:
    """The output folder of a recipe: pretrained ones name their backbone and a non-default selection."""
    if recipe not in PRETRAINED_RECIPES:
        return recipe
    return f"{recipe}_{args.backbone}" + ("_synthselect" if args.select == "synthetic" else "")


def run_recipe(recipe: str, args, kitti: Path, real_train: list[str]):
    from sneroadseg.workflows.train import TrainConfig, train

    if recipe in PRETRAINED_RECIPES:
        run = args.out / run_name(recipe, args) / "model"
        shutil.rmtree(run, ignore_errors=True)
        t = time.perf_counter()
        result = train(pretrained_config(recipe, args, kitti, real_train, run))
        return result, time.perf_counter() - t, run / "best.pt"
    later = RECIPES.index(recipe)
    depth = "lidar" if later >= 1 else "exact"
    tr, va = synthetic_sets(args.out, args.train, args.val, args.render_size, args.seed, depth,
                            args.lidar_range_noise, args.paved_verges)
    run = args.out / recipe / "model"
    shutil.rmtree(run, ignore_errors=True)
    epochs, limit = (args.epochs, None) if args.epochs else (200, 60 * args.minutes)
    cfg = TrainConfig(data=str(tr), val=str(va), size=args.size, levels=args.levels, epochs=epochs, batch_size=2,
                      lr=0.02, lr_step=max(2, epochs // 3) if args.epochs else 8, lr_gamma=0.5, patience=None,
                      out=str(run), seed=args.seed, device="cpu", in_memory=True, num_threads="auto",
                      progress=False, time_limit_s=limit, time_limit_ahead=limit is not None,
                      rgb_data=str(kitti) if later >= 2 else None, rgb_frames=real_train if later >= 2 else None,
                      normal_dropout=0.5 if later >= 2 else 0.0, appearance="camera" if later >= 3 else "basic",
                      grad_clip=args.grad_clip, missing_normals=args.missing_normals,
                      normal_method=args.normals.method, normal_radius=args.normals.radius,
                      real_appearance=args.real_appearance if later >= 2 else 0.0, zoom=args.zoom)
    t = time.perf_counter()
    result = train(cfg)
    return result, time.perf_counter() - t, run / "best.pt"


def score(checkpoint: Path, kitti: Path, size, out: Path, normals) -> dict:
    from sneroadseg import io as sio
    from sneroadseg.model.checkpoint import model_from_checkpoint
    from sneroadseg.workflows.predict import overlay, overlay_threshold_index
    from sneroadseg.workflows.real import score_real

    model = model_from_checkpoint(checkpoint).eval()
    s = score_real(model, kitti, out / "rgbd_test", size, normals, rgbd_without_normals=True)
    level = min(3, model.levels)
    k, _ = overlay_threshold_index("maxf", s["rgbd"]["perspective"][level - 1])
    for f in s["rgbd"]["frames"]:
        nat, conf = f["nat"], f["confs"][level - 1]
        sio.write_png(out / "confidence" / nat.frame.gt_file, conf)
        sio.write_png(out / "overlay" / f"{nat.frame.name}.png", overlay(nat.rgb, conf >= k, nat.road, nat.valid))
    return s


def tta_table(checkpoints: list[Path], modes: list[str], kitti: Path, size, work: Path, normals) -> None:
    """Level-3 MaxF (perspective / BEV) of each checkpoint under each test-time augmentation."""
    from sneroadseg.model.checkpoint import model_from_checkpoint
    from sneroadseg.workflows.real import score_real

    print("\n| checkpoint | test-time augmentation | RGB-D MaxF persp | RGB-D MaxF BEV | held-out MaxF persp "
          "| held-out MaxF BEV | RGB-D as RGB-only MaxF persp | RGB-D as RGB-only MaxF BEV |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for ck in checkpoints:
        model = model_from_checkpoint(ck).eval()
        lv = min(3, model.levels) - 1
        for mode in modes:
            s = score_real(model, kitti, work / "rgbd_test", size, normals, rgbd_without_normals=True, tta=mode)
            cells = [100 * s[k][v][lv].maxf for k in ("rgbd", "rgb", "rgbd_rgb") for v in ("perspective", "bev")]
            print(f"| {ck.parent.parent.name}/{ck.name} | {mode} | " + " | ".join(f"{c:.1f}" for c in cells) + " |",
                  flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kitti", type=Path, default=REPO.parent / "shared" / "data" / "kitti_road")
    p.add_argument("--out", type=Path, default=REPO / "bench" / "out" / "real_roads")
    p.add_argument("--recipes", default=",".join(RECIPES))
    p.add_argument("--minutes", type=float, default=8.0, help="training budget per recipe (default 8)")
    p.add_argument("--epochs", type=int, default=0,
                   help="train this many epochs per recipe instead of a time budget (the same work for "
                        "every recipe whatever the machine's load)")
    p.add_argument("--train", type=int, default=40, help="synthetic training scenes (default 40)")
    p.add_argument("--val", type=int, default=12, help="synthetic validation scenes (default 12)")
    p.add_argument("--size", default="320x96", help="network input WxH (default 320x96)")
    p.add_argument("--render-size", default="621x188", help="synthetic scene WxH (default 621x188)")
    p.add_argument("--levels", type=int, default=3)
    p.add_argument("--backbone", default="efficientnet_lite0", help="pretrained recipes' backbone")
    p.add_argument("--lr", type=float, default=1e-3, help="pretrained recipes: decoder lr (AdamW; 1e-3)")
    p.add_argument("--encoder-lr", type=float, default=3e-4, help="pretrained recipes: encoder lr (3e-4)")
    p.add_argument("--batch-size", type=int, default=4, help="pretrained recipes: batch (4)")
    p.add_argument("--max-epochs", type=int, default=30,
                   help="pretrained recipes under a time budget: the cosine schedule's length (30)")
    p.add_argument("--select", choices=("real", "synthetic"), default="real",
                   help="pretrained recipes: choose best.pt on the 12 real validation frames (default) or on "
                        "the synthetic validation scenes")
    p.add_argument("--score-last", action="store_true",
                   help="also score each recipe's last.pt (the last epoch, no model selection)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--grad-clip", type=float, default=None, help="largest gradient norm per step (default: none)")
    p.add_argument("--missing-normals", choices=("zeros", "skip"), default="zeros",
                   help="RoadSegPlus(missing_normals=...) for every recipe (default zeros)")
    p.add_argument("--real-appearance", type=float, default=0.0, metavar="P",
                   help="recipes with real frames: chance that a synthetic sample takes its colours from a "
                        "real training frame (TrainConfig.real_appearance; default 0)")
    p.add_argument("--paved-verges", type=float, default=0.0, metavar="P",
                   help="synthetic scenes: chance that a road-level side is paved beyond its shoulder "
                        "(SceneConfig.paved_verges; default 0)")
    p.add_argument("--zoom", type=float, default=0.0, metavar="Z",
                   help="every recipe: random zoom crops up to 1 + Z (TrainConfig.zoom; default 0)")
    p.add_argument("--lidar-range-noise", type=float, default=0.02, metavar="M",
                   help="recipes with LiDAR-made depth: standard deviation of the simulated ranges (default 0.02 m)")
    p.add_argument("--normals", default="sne_plus:1",
                   help="normal estimator of the network input, METHOD:RADIUS, for training and the "
                        "real test frames alike (default sne_plus:1)")
    p.add_argument("--tta", default="", metavar="MODES",
                   help="also score best.pt and last.pt at level 3 under these test-time augmentations "
                        "(comma-separated, of none, flip, normals, flip+normals; sneroadseg.model.tta)")
    p.add_argument("--score", default="", metavar="CHECKPOINTS",
                   help="train nothing: print the --tta table (default: every mode) for these checkpoints "
                        "(comma-separated)")
    args = p.parse_args(argv)
    from sneroadseg.model.tta import TTA_MODES
    from sneroadseg.normals import NormalChoice

    modes = [m for m in args.tta.split(",") if m] or (list(TTA_MODES) if args.score else [])
    if any(m not in TTA_MODES for m in modes):
        p.error(f"--tta modes are {', '.join(TTA_MODES)}")

    method, _, radius = args.normals.partition(":")
    try:
        args.normals = NormalChoice(method, int(radius or 1))
    except ValueError as e:
        p.error(f"--normals {args.normals}: {e}")
    args.size = tuple(int(t) for t in args.size.lower().split("x"))
    args.render_size = tuple(int(t) for t in args.render_size.lower().split("x"))
    recipes = [r for r in args.recipes.split(",") if r]
    if any(r not in RECIPES for r in recipes):
        p.error(f"recipes are {', '.join(RECIPES)}")
    kitti = args.kitti.resolve()
    args.out.mkdir(parents=True, exist_ok=True)
    from sneroadseg.kitti import KittiRoad
    from sneroadseg.workflows.real import real_splits

    if args.score:
        cks = [Path(c) for c in args.score.split(",") if c]
        missing = [str(c) for c in cks if not c.is_file()]
        if missing:
            p.error(f"--score: no such checkpoint: {', '.join(missing)}")
        tta_table(cks, modes, kitti, args.size, args.out, args.normals)
        return 0
    real_train, held_out = real_splits([f.name for f in KittiRoad(kitti)])
    rows = {}
    for recipe in recipes:
        result, secs, best = run_recipe(recipe, args, kitti, real_train)
        name = run_name(recipe, args)
        rows[name] = (result, secs, score(best, kitti, args.size, args.out / name, args.normals))
        if args.score_last:
            rows[f"{name} (last.pt)"] = (result, secs, score(best.with_name("last.pt"), kitti, args.size,
                                                             args.out / name / "last", args.normals))
        recipe = name
        s = rows[recipe][2]
        print(f"{recipe}: {result.epochs_run} epochs in {secs:.0f} s; level 3 real RGB-D MaxF "
              f"{100 * s['rgbd']['perspective'][2].maxf:.1f} % / BEV {100 * s['rgbd']['bev'][2].maxf:.1f} %",
              file=sys.stderr, flush=True)

    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?")
    budget = f"{args.epochs} epochs" if args.epochs else f"{args.minutes:g} min"
    print(f"\nRoadSeg+ ({args.levels} levels; ResNet-18, pretrained recipes {args.backbone} with AdamW "
          f"lr {args.lr:g} / encoders {args.encoder_lr:g}, batch {args.batch_size}, cosine over "
          f"{args.epochs or args.max_epochs} epochs) trained {budget} per recipe on {cpu} "
          f"(num_threads auto), {args.train} + {args.val} synthetic scenes at {args.render_size[0]} x "
          f"{args.render_size[1]}, input {args.size[0]} x {args.size[1]}, seed {args.seed}, "
          f"{'no gradient clipping' if args.grad_clip is None else f'gradient norm clipped to {args.grad_clip:g}'}, "
          f"missing normals {args.missing_normals} (pretrained recipes: skip), normals {args.normals.label}, "
          f"real appearance {args.real_appearance:g}, LiDAR range noise {args.lidar_range_noise:g} m, "
          f"zoom {args.zoom:g}, paved verges {args.paved_verges:g}; "
          f"{len(real_train)} real RGB-only training frames, {len(held_out)} held out\n")
    print("| recipe | epochs | train s | level | RGB-D MaxF persp | RGB-D MaxF BEV | RGB-D AP persp | RGB-D AP BEV "
          "| held-out MaxF persp | held-out MaxF BEV | held-out AP persp | held-out AP BEV "
          "| RGB-D as RGB-only MaxF persp | RGB-D as RGB-only MaxF BEV |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for recipe, (result, secs, s) in rows.items():
        for lv in range(args.levels):
            m = [s["rgbd"]["perspective"][lv], s["rgbd"]["bev"][lv], s["rgb"]["perspective"][lv], s["rgb"]["bev"][lv]]
            print(f"| {recipe} | {result.epochs_run} | {secs:.0f} | {lv + 1} | {100 * m[0].maxf:.1f} | {100 * m[1].maxf:.1f} "
                  f"| {100 * m[0].ap:.1f} | {100 * m[1].ap:.1f} | {100 * m[2].maxf:.1f} | {100 * m[3].maxf:.1f} "
                  f"| {100 * m[2].ap:.1f} | {100 * m[3].ap:.1f} | {100 * s['rgbd_rgb']['perspective'][lv].maxf:.1f} "
                  f"| {100 * s['rgbd_rgb']['bev'][lv].maxf:.1f} |")
    if modes:
        cks = [args.out / r / "model" / n for r in rows if not r.endswith("(last.pt)") for n in ("best.pt", "last.pt")]
        tta_table([c for c in cks if c.is_file()], modes, kitti, args.size, args.out, args.normals)
    return 0


if __name__ == "__main__":
    sys.exit(main())
