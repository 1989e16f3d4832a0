# srpo_tokens few-shot SFT with the keypoint state (srpo-bench online_layouts --sft_recipe):
# srpo_tokens_one_shot.yaml plus observation.environment_state (TCP position and the task's
# keypoints relative to the TCP, what a perception stack reports), so a handful of demonstrations
# on different layouts can reach layouts none of them showed; from the images alone they do not.
# srpo-train --config_path=policies/srpo_tokens_few_shot_keypoints.yaml \
#   --policy.discover_packages_path=srpo_lerobot.policies.srpo_tokens \
#   --dataset.root=DEMO --output_dir=OUT --seed=S
policy:
  type: srpo_tokens
  device: cpu
  push_to_hub: false
  chunk_size: 8
  n_action_steps: 8
  n_bins: 256
  image_channels: 32
  image_embedding_dim: 128
  hidden_dim: 256
  use_env_state: true
input_features:
  [observation.images.front, observation.images.wrist, observation.state, observation.environment_state]
weighting: bc
batch_size: 16
steps: 3000
save_freq: 3000
log_freq: 100
