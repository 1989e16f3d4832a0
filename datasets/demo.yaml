# The srpo-demo dataset (srpo_lerobot/demo.py): one task, the paper's failure mix, enough failures
# (~60) for progress-weighted training to have something to reweight, and enough successes
# (~140) for state ACT to generalise over layouts; a few minutes on 2 cores.
#   srpo-record --config_path=datasets/demo.yaml --dataset.root=outputs/demo/dataset --seed=0
task: put_apple
num_episodes: 200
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
