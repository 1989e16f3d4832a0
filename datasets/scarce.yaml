# Scarce successes: two tasks round-robin, 200 episodes each, only 20 % successes (half clean,
# half imperfect: pause, regrasp, jitter, detour, slow) and 80 % failures, a quarter of them
# (20 % of all episodes) near misses that do everything but the last step, the rest spread over
# the five failure kinds of the paper mix. Tests whether progress weighting still finds the good
# behaviour when most data fails, much of it close to succeeding.
#   srpo-record --config_path=datasets/scarce.yaml --dataset.root=datasets/scarce
task: put_apple,select_card
num_episodes: 400
image_size: 96
fps: 10
seed: 2000
mix:
  clean: 0.10
  pause: 0.02
  regrasp: 0.02
  jitter: 0.02
  detour: 0.02
  slow: 0.02
  near_miss: 0.20
  grasp_miss: 0.12
  drop: 0.12
  wrong_object: 0.12
  stall: 0.12
  timeout: 0.12
