# srpo_tokens few-shot SFT from the state alone, as srpo_tokens_few_shot_state.yaml, with the
# learning rate decayed as the state ACT recipe decays it (cosine from 3e-4 to 3e-6 over 8,000
# steps, 200 warm-up steps) instead of the policy's constant rate: the last weights are then
# an average over a shrinking step instead of the latest noisy step.
# srpo-train --config_path=policies/srpo_tokens_few_shot_state_cosine.yaml \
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
use_policy_training_preset: false
optimizer:
  type: adamw
  lr: 3.0e-4
  weight_decay: 1.0e-4
  grad_clip_norm: 1.0
scheduler:
  type: cosine_decay_with_warmup
  num_warmup_steps: 200
  num_decay_steps: 8000
  peak_lr: 3.0e-4
  decay_lr: 3.0e-6
input_features: [observation.state, observation.environment_state]
weighting: bc
batch_size: 16
steps: 8000
save_freq: 8000
log_freq: 100
