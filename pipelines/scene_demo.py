"""Pictures and numbers of the world at its start camera: a contact sheet of sample scenes
(the 64x64 policy view with the amodal box and v, next to an overview showing the camera, the
cube, the goal and the distractors) and occlusion / lifting statistics over many starts.

    python -m pipelines.scene_demo --out docs/scenes.png --stats results/scene_stats.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from control.sim import PushWorld, WorldConfig, sample_scene
from data.io import git_sha, write_bytes, write_json
from perception.boxes import box_centre
from perception.camera import lift_to_plane

# cv2 after control.sim (which picks the GL backend before mujoco loads)
import cv2  # noqa: E402

UPSCALE = 4
LABEL_PX = 22


def _annotated_policy_view(world: PushWorld) -> np.ndarray:
    img = world.render_rgb()
    view = world.cube_view()
    big = cv2.resize(img, None, fx=UPSCALE, fy=UPSCALE, interpolation=cv2.INTER_NEAREST)
    if view.amodal_box_xyxy is not None:
        x1, y1, x2, y2 = (view.amodal_box_xyxy * UPSCALE).astype(int)
        cv2.rectangle(big, (x1, y1), (x2 - 1, y2 - 1), (0, 255, 0), 2)
    n = world.scene.n_distractors
    label = f"v={view.visible_fraction:.2f} d={n}"
    strip = np.zeros((LABEL_PX, big.shape[1], 3), np.uint8)
    cv2.putText(strip, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([strip, big], axis=0)


def contact_sheet(cfg: WorldConfig, n_scenes: int, seed: int) -> np.ndarray:
    world = PushWorld(cfg)
    rng = np.random.default_rng(seed)
    tiles = []
    size = cfg.image_size_px * UPSCALE
    for _ in range(n_scenes):
        world.reset(sample_scene(rng, cfg, with_distractors=True))
        policy = _annotated_policy_view(world)
        overview = world.render_overview(size + LABEL_PX, int(size * 4 / 3))
        tiles.append(np.concatenate([policy, np.full((size + LABEL_PX, 4, 3), 255, np.uint8), overview], axis=1))
    rows = []
    for i in range(0, len(tiles), 2):
        pair = tiles[i : i + 2]
        if len(pair) == 1:
            pair.append(np.full_like(pair[0], 255))
        rows.append(np.concatenate([pair[0], np.full((size + LABEL_PX, 12, 3), 255, np.uint8), pair[1]], axis=1))
    sheet = np.concatenate([np.concatenate([r, np.full((8, r.shape[1], 3), 255, np.uint8)], axis=0) for r in rows], axis=0)
    return sheet


def start_statistics(cfg: WorldConfig, n_scenes: int, seed: int, lift_heights_m=(0.03, 0.04)) -> dict:
    """Occlusion at the start camera (v < 0.2 by distractor count), framing, cube size and
    the lifting error of fully visible cubes for each lifting-plane height."""
    world = PushWorld(cfg)
    rng = np.random.default_rng(seed)
    v_by_count: dict[int, list[float]] = {k: [] for k in range(len(cfg.distractors) + 1)}
    in_frame, amodal_px, lift_err = [], [], {h: [] for h in lift_heights_m}
    v_clear = []
    n = cfg.image_size_px
    t0 = time.perf_counter()
    for _ in range(n_scenes):
        scene = sample_scene(rng, cfg, with_distractors=True)
        world.reset(scene)
        view = world.cube_view()
        v_by_count[scene.n_distractors].append(view.visible_fraction)
        b = view.amodal_box_xyxy
        full = b is not None and b[0] > 0 and b[1] > 0 and b[2] < n and b[3] < n
        in_frame.append(full)
        amodal_px.append(view.amodal_pixels)
        # the same scene with its distractors removed: the arm is the only occluder
        world.reset(scene.__class__(**{**scene.__dict__, "distractor_present": (False,) * len(cfg.distractors)}))
        clear = world.cube_view()
        v_clear.append(clear.visible_fraction)
        if full and clear.visible_fraction == 1.0:
            for h in lift_heights_m:
                p = lift_to_plane(box_centre(clear.amodal_box_xyxy), world.camera_pose(), world.intrinsics, cfg.table_top_z + h)
                lift_err[h].append(float(np.linalg.norm(p[:2] - world.cube_xy)))
    return {
        "n_scenes": n_scenes,
        "seed": seed,
        "seconds": round(time.perf_counter() - t0, 1),
        "v_below_0.2_by_distractor_count": {str(k): (round(float(np.mean(np.array(v) < 0.2)), 3) if v else None) for k, v in v_by_count.items()},
        "scenes_by_distractor_count": {str(k): len(v) for k, v in v_by_count.items()},
        "mean_v_by_distractor_count": {str(k): (round(float(np.mean(v)), 3) if v else None) for k, v in v_by_count.items()},
        "without_distractors": {"mean_v": round(float(np.mean(v_clear)), 3), "v_below_0.2": round(float(np.mean(np.array(v_clear) < 0.2)), 3)},
        "cube_fully_in_frame": round(float(np.mean(in_frame)), 3),
        "amodal_px": {"median": float(np.median(amodal_px)), "mean": round(float(np.mean(amodal_px)), 1)},
        "lifting_error_m_fully_visible": {
            f"plane_{h * 100:.0f}cm_above_table": {
                "n": len(e),
                "median": round(float(np.median(e)), 4),
                "p90": round(float(np.percentile(e, 90)), 4),
                "within_2.5cm": round(float(np.mean(np.array(e) < 0.025)), 3),
            }
            for h, e in lift_err.items()
        },
        "reference_original_scene": {"v_below_0.2_by_distractor_count": {"0": 0.0, "1": 0.36, "2": 0.61, "3": 0.75},
                                      "mean_v_without_distractors": 0.84, "amodal_px": 100},
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("docs/scenes.png"), help="contact sheet PNG")
    p.add_argument("--scenes", type=int, default=8, help="scenes on the contact sheet")
    p.add_argument("--stats", type=Path, default=None, help="also write start statistics JSON here")
    p.add_argument("--stats-scenes", type=int, default=1000, help="scenes for the statistics")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.scenes < 1 or args.stats_scenes < 1:
        p.error("--scenes and --stats-scenes must be >= 1")
    cfg = WorldConfig()
    sheet = contact_sheet(cfg, args.scenes, args.seed)
    ok, png = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    write_bytes(args.out, png.tobytes())
    print(f"contact sheet: {args.out} ({args.scenes} scenes, seed {args.seed})")
    if args.stats:
        stats = start_statistics(cfg, args.stats_scenes, args.seed)
        stats["command"] = "python -m pipelines.scene_demo " + " ".join(sys.argv[1:] if argv is None else argv)
        stats["git_sha"] = git_sha()
        write_json(args.stats, stats)
        print(json.dumps({k: stats[k] for k in ("v_below_0.2_by_distractor_count", "without_distractors",
                                                 "cube_fully_in_frame", "amodal_px", "lifting_error_m_fully_visible")}, indent=1))
        print(f"statistics: {args.stats}")


if __name__ == "__main__":
    main()
