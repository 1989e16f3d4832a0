# Imperfect operator: two tasks round-robin, 200 episodes each, the paper's 70 % successes but
# mostly with an operator's imperfections (shaky hand `jitter`, curved `detour`, half-speed `slow`,
# plus pauses and regrasps; a few clean), and the paper mix's 30 % failures (6 % each of the five
# real-robot kinds). Tests whether weighting prefers the clean, direct ways to succeed.
#   srpo-record --config_path=datasets/operator.yaml --dataset.root=datasets/operator
task: put_apple,select_card
num_episodes: 400
image_size: 96
fps: 10
seed: 3000
mix:
  clean: 0.10
  jitter: 0.15
  detour: 0.15
  slow: 0.15
  pause: 0.075
  regrasp: 0.075
  grasp_miss: 0.06
  drop: 0.06
  wrong_object: 0.06
  stall: 0.06
  timeout: 0.06
