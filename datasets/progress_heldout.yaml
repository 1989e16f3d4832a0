# Held-out data for the Progress Reward Benchmark (srpo-bench progress): fold_towel, put_apple and
# put_pear round-robin (pinned: `all` grew select_card, whose card names make tasks of 1-5
# episodes, and wipe_board), the paper's failure mix (~7:3 successes:failures; the benchmark
# subsamples each task to 7:3).
# Recorded for bench/results/progress.json at commit 3bd4ef3 (same episodes per task as the
# first recording at b6a5f7f, when `all` meant these three tasks):
#   python -m srpo_lerobot.scripts.record --config_path=datasets/progress_heldout.yaml \
#     --dataset.root=datasets/progress_heldout --num_workers=1
#   python -m srpo_lerobot.scripts.bench progress --dataset.root=datasets/progress_heldout --seed=0
task: fold_towel,put_apple,put_pear
num_episodes: 100
image_size: 96
fps: 10
seed: 1000
mix:
  clean: 0.50
  pause: 0.10
  regrasp: 0.10
  grasp_miss: 0.06
  drop: 0.06
  wrong_object: 0.06
  stall: 0.06
  timeout: 0.06
