# srpo_tokens few-shot SFT from the state alone (srpo-bench online_layouts --sft_recipe): joint
# state plus the keypoint state (TCP position and the task's keypoints relative to the TCP, what a
# perception stack reports), no camera. The online reward still reads the rollouts' front camera
# (the world model); the policy does not, so it trains and acts many times faster than the
# image recipes on a CPU.
# srpo-train --config_path=policies/srpo_tokens_few_shot_state.yaml \
#   --policy.discover_packages_path=srpo_lerobot.policies.srpo_tokens \
#   --dataset.root=DEMO --output_dir=OUT --seed=S
policy:
  type: srpo_tokens
  device: cpu
  push_to_hub: false
  chunk_size: 8
  n_action_steps: 8
  n_bins: 256
  hidden_dim: 256
  use_env_state: true
input_features: [observation.state, observation.environment_state]
weighting: bc
batch_size: 16
steps: 3000
save_freq: 3000
log_freq: 100
