# The paper's benchmark data, scaled down: every task round-robin, 200 episodes each, with the
# failure mix of the paper's real-robot data (700 successes / 300 failures per task). Successes
# include imperfect ones (pauses, regrasps); failures are spread evenly over the five kinds seen
# on the real robot. This is srpo-record's default mix (sim_xarm7.recording.PAPER_FAILURE_MIX).
#   srpo-record --config_path=datasets/paper_mix.yaml --dataset.root=datasets/paper_mix
task: all
num_episodes: 1000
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
