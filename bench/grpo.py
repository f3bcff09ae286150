"""Benchmark: SAFE-GRPO after imitation, on rendered sim samples of the semantic demo city, against the
imitation policy it starts from (the baseline, measured in the same run).

    .venv/bin/python bench/grpo.py [--quick] [--il-steps 400] [--rl-steps 60]

1. Data: the semantic city (`write_semantic_city`), `plan_trajectories` preset small (8 standard
   trajectories, 2 recoveries each), rendered by `render_views` (224x160, 2 frames/s, pedestrians; one
   recording per standard trajectory), `build_samples` at 1 Hz, splits by recording 0.75 / 0 / 0.25.
2. Imitation: the `tiny` preset on the sim family (48x64 observations), `--il-steps`.
3. SAFE-GRPO: the `safe_grpo` preset from that run (`--init`, `--maps`), `--rl-steps` (8 contexts x 8
   rollouts a step; only the action expert learns).
4. Both evaluated on the test split by `socnav evaluate --maps`: SAFE-GRPO's mean reward (deterministic
   predictions, no exploration noise) and its terms, the clearance of the predicted waypoints, their share
   on traversable cells, and MAOE.
Target: the total reward on the held-out test samples rises (after / before > 1): the objective the stage
optimises generalises beyond its training contexts. MAOE is reported, not targeted (SAFE-GRPO trades
imitation for clearance, as the paper says). `--quick`: tiny sizes, mechanics only. Exit 1 when missed.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _checks import report  # noqa: E402

from pipelines import build_samples, evaluate, plan_trajectories, render_views  # noqa: E402
from pipelines import train as train_stage  # noqa: E402
from socnav_data.sim.synthetic import write_semantic_city  # noqa: E402
from socnav_data.sim.views import WalkTiming  # noqa: E402
from socnav_data.splits import SplitSpec  # noqa: E402
from socnav_data.training.train import FamilyWeights  # noqa: E402

SPLITS = SplitSpec(0.75, 0.0, 0.25, seed=4)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 trajectories, a few steps: mechanics only, no target")
    ap.add_argument("--il-steps", type=int, default=400)
    ap.add_argument("--rl-steps", type=int, default=60)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    if args.quick:
        args.il_steps, args.rl_steps = 4, 2
    tmp = Path(tempfile.mkdtemp(prefix="socnav-bench-grpo-"))
    checks: list = []
    try:
        t0 = time.perf_counter()
        yml, net = write_semantic_city(tmp / "maps", "city")
        plan_trajectories.run(plan_trajectories.PRESETS["small"], yml, net, tmp / "plan")
        rcfg = replace(render_views.PRESETS["default"], split_unit="trajectory", max_trajectories=2 if args.quick else 0,
                       timing=WalkTiming(frame_rate_hz=2.0, pose_rate_hz=10.0))
        views = render_views.run(rcfg, tmp / "plan", yml, tmp / "episodes", workers=args.workers, progress=False)
        built = build_samples.run(replace(build_samples.PRESETS["default"], splits=SPLITS), [tmp / "episodes"],
                                  tmp / "samples", workers=args.workers, progress=False)
        print(f"{'quick mode: mechanics only, no target applies. ' if args.quick else ''}data: {views.counts['total']} "
              f"rendered Episodes ({views.manifest['stats']['frames']} frames), {built.counts['total']} samples "
              f"{built.counts['by_split']}, built in {time.perf_counter() - t0:.0f} s")
        small = {"image_height": 48, "image_width": 64}
        il = replace(train_stage.PRESETS["tiny"], steps=args.il_steps, families=FamilyWeights(video=0.0, sim=1.0, real=0.0),
                     checkpoint_every=args.il_steps, **small)
        t = time.perf_counter()
        train_stage.run(il, [tmp / "samples"], tmp / "il", progress=False)
        il_s = time.perf_counter() - t
        rl = replace(train_stage.PRESETS["safe_grpo"], steps=args.rl_steps, checkpoint_every=args.rl_steps, **small)
        t = time.perf_counter()
        res = train_stage.run(rl, [tmp / "samples"], tmp / "rl", init=tmp / "il", maps=[yml], progress=False)
        rl_s = time.perf_counter() - t
        split = "test" if built.counts["by_split"].get("test") else "train"
        out = {}
        for name in ("il", "rl"):
            evaluate.run(tmp / name, [tmp / "samples"], tmp / f"eval_{name}", split=split, maps=[yml], progress=False)
            out[name] = json.loads((tmp / f"eval_{name}" / "metrics.json").read_text())
        print(f"imitation {args.il_steps} steps in {il_s:.0f} s; SAFE-GRPO {args.rl_steps} steps in {rl_s:.0f} s "
              f"({res.counts['steps']} done); evaluated on {split} ({out['il']['social']['samples']} samples with a map)")
        rows = [("reward total", "reward_total"), ("reward social", "reward_social"), ("reward expert", "reward_expert"),
                ("reward smooth", "reward_smooth"), ("reward eff", "reward_eff"), ("clearance of waypoints, m", "clearance_m"),
                ("waypoints on traversable cells", "on_traversable")]
        print(f"{'':34s} {'imitation':>10s} {'SAFE-GRPO':>10s} {'expert':>10s}")
        for label, key in rows:
            exp = {"reward_total": "reward_total_expert", "clearance_m": "clearance_expert_m"}.get(key)
            e = f"{out['il']['social'][exp]:10.3f}" if exp else f"{'':10s}"
            print(f"{label:34s} {out['il']['social'][key]:10.3f} {out['rl']['social'][key]:10.3f} {e}")
        maoe = (out["il"]["maoe_deg"]["all"], out["rl"]["maoe_deg"]["all"])
        print(f"{'MAOE all, deg':34s} {maoe[0]:10.2f} {maoe[1]:10.2f}")
        ratio = out["rl"]["social"]["reward_total"] / out["il"]["social"]["reward_total"]
        checks.append(("SAFE-GRPO / imitation, total reward on held-out samples", ratio, "> 1.0",
                       None if args.quick else ratio > 1.0))
        checks.append(("SAFE-GRPO / imitation, share of waypoints on traversable cells",
                       out["rl"]["social"]["on_traversable"] / max(out["il"]["social"]["on_traversable"], 1e-9), "", None))
        checks.append(("SAFE-GRPO - imitation, MAOE all, deg", maoe[1] - maoe[0], "", None))
        print(f"RESULT safe_grpo/imitation reward ratio {ratio:.3f}")
        return report(checks, 64, "8.3f")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
