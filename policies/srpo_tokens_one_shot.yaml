# srpo_tokens one-shot SFT (the SRPO paper's starting point: one demonstration per task, BC),
# before srpo-online. 256 bins x 8 dims x 8-step chunks decoded in parallel; both cameras (96 px),
# state and the task string; ~4.5M parameters, CPU-sized.
# srpo-train --config_path=policies/srpo_tokens_one_shot.yaml \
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
input_features: [observation.images.front, observation.images.wrist, observation.state]
weighting: bc
batch_size: 16
steps: 3000
save_freq: 3000
log_freq: 100
