"""srpo-viz: Rerun recordings and PNG plots of SRPO progress curves.

Users look at progress curves beside the video to trust (or distrust) the reward before they
train on it. Reads the dataset and the `srpo_progress.parquet` that `srpo-score` wrote beside it.

    srpo-viz --dataset.root=DIR --episodes='[0,5]' --save=out.rrd   # headless
    srpo-viz --dataset.root=DIR --serve=true                          # web viewer on localhost
    srpo-viz --dataset.root=DIR                                       # spawns the Rerun viewer
"""

import draccus

from srpo_lerobot.datasets.episodes import DatasetError
from srpo_lerobot.utils.cli import configure_logging
from srpo_lerobot.viz.rerun_views import VizConfig, visualize


def main() -> None:
    configure_logging("%(message)s")
    cfg = draccus.parse(VizConfig)
    try:
        result = visualize(cfg)
    except (DatasetError, ValueError) as err:
        raise SystemExit(f"srpo-viz: {err}") from None
    if result["rrd"]:
        print(f"recording: {result['rrd']}  (open with: rerun {result['rrd']})")
    print("plots: " + ", ".join(result["plots"]))


if __name__ == "__main__":
    main()
