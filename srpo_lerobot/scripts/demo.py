"""srpo-demo: the whole offline SRPO pipeline on the embedded default, as a newcomer's first run.

Each stage is one of the real commands (srpo-record, srpo-score, srpo-train, srpo-eval,
srpo-viz) run with the demo recipes (`datasets/demo.yaml`, `policies/act_state_demo.yaml`);
this module only sequences them and writes `report.md`. A stage whose command line and recipe
files are unchanged and whose outputs exist is reused, so a re-run after an interruption
continues where it stopped.

    srpo-demo --output_dir=outputs/demo --seed=0        # make demo
    srpo-demo --force=true                               # make demo FORCE=1
"""

import json
import time
from pathlib import Path

import draccus

from srpo_lerobot.pipelines.demo import DemoConfig, format_interval, run_demo, write_report
from srpo_lerobot.utils.cli import configure_logging, stop_on_sigterm


def main() -> None:
    configure_logging("%(message)s")
    stop_on_sigterm()
    cfg = draccus.parse(DemoConfig)
    missing = [str(p) for p in (cfg.dataset_recipe, cfg.policy_recipe) if not Path(p).is_file()]
    if missing:
        raise SystemExit(
            f"srpo-demo: recipe not found: {', '.join(missing)}; pass --dataset_recipe=FILE / "
            "--policy_recipe=FILE (the defaults are datasets/demo.yaml, policies/act_state_demo.yaml)"
        )
    out = cfg.output_dir.resolve()
    start = time.perf_counter()
    seconds = run_demo(cfg)
    report = write_report(cfg, seconds)
    total = time.perf_counter() - start
    evals = json.loads((out / "report.json").read_text())["eval"]
    print("\n" + "=" * 72)
    print(f"srpo-demo finished in {total / 60:.1f} min")
    for arm, agg in evals.items():
        print(f"  {arm:>12}: success {format_interval(agg)} over {agg['num_episodes']} episodes")
    print(f"  report:    {report}")
    print(f"  rerun:     rerun {out / 'progress.rrd'}")
    print("=" * 72)


if __name__ == "__main__":
    main()
