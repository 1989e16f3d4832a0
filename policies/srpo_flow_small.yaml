# srpo_flow (compact pi0-like flow matching) from both cameras (96 px), state and the task string;
# sized for CPUs: 0.95M parameters; measured 1.2-1.5 s per batch-32 step including AV1 decoding on
# a busy shared 2-core machine (OMP_NUM_THREADS=1; 2 threads there were ~20x slower).
# srpo-train --config_path=policies/srpo_flow_small.yaml \
#   --policy.discover_packages_path=srpo_lerobot.policies.srpo_flow \
#   --dataset.root=DIR --output_dir=OUT --seed=S
policy:
  type: srpo_flow
  device: cpu
  push_to_hub: false
  chunk_size: 10
  n_action_steps: 10
  image_encoder_width: 32
  image_token_grid: 4
  tokenizer_vocab_size: 1024
  tokenizer_max_length: 16
  dim_model: 128
  n_heads: 4
  dim_feedforward: 256
  n_prefix_layers: 2
  n_expert_layers: 2
  num_inference_steps: 10
input_features: [observation.images.front, observation.images.wrist, observation.state]
weighting: awr
batch_size: 32
steps: 5000
save_freq: 1000
log_freq: 100
