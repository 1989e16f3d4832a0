# A small single-task dataset for quick end-to-end runs (score, train, eval) with the paper mix.
#   python -m srpo_lerobot.record --config_path=datasets/put_apple_small.yaml --dataset.root=datasets/put_apple_small
task: put_apple
num_episodes: 60
image_size: 96
fps: 10
seed: 0
mix:
  clean: 0.50
  pause: 0.10
  regrasp: 0.10
  grasp_miss: 0.06
  drop: 0.06
  wrong_object: 0.06
  stall: 0.06
  timeout: 0.06
