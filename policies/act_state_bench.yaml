# The policy benchmark's ACT (srpo-bench policy): state only (observation.state +
# observation.environment_state, whose TCP-relative keypoints make layouts learnable), 10-step
# chunks of which 5 are executed before re-planning, lr 3e-4 (ACT's 1e-5 default is for a
# pretrained backbone: 1e-4 gave 4/30, 3e-4 18/30 for filtered BC on put_apple, 30 eval episodes).
# Steps: the policy is data-hungry here. Filtered BC on put_apple, validation seeds 100000-100029
# (30 episodes, never the benchmark's evaluation seeds): 17/30 at 2,500 steps, 28/30 at 5,000,
# 30/30 at 7,500 and 10,000; awr_trajectory 17, 29, 25, 25/30. 8,000 steps keep an arm (2 seeds,
# trained and evaluated) within 30 minutes on 2 cores.
# Learning rate: cosine decay from 3e-4 to 3e-6 (200 warm-up steps) instead of ACT's constant rate,
# whose last checkpoint depends on where the noise leaves it: awr_trajectory, validation seeds,
# 50 episodes, training seeds 0 / 1: constant 49 / 20 of 50 (4,000 steps: 47 / 9), cosine 49 / 48.
# Weighted sampling: weighting the loss instead (AWR's effective batch is 20-60 %) starves it.
#   srpo-train --config_path=policies/act_state_bench.yaml --dataset.root=DIR --weighting=awr --output_dir=OUT --seed=S
policy:
  type: act
  device: cpu
  chunk_size: 10
  n_action_steps: 5
  dim_model: 128
  dim_feedforward: 512
  n_heads: 4
  n_encoder_layers: 2
  n_decoder_layers: 1
  n_vae_encoder_layers: 2
  latent_dim: 16
# LeRobot's ACT preset has no scheduler: the optimizer and scheduler are given here instead.
use_policy_training_preset: false
optimizer:
  type: adamw
  lr: 3.0e-4
  weight_decay: 1.0e-4  # ACT's default
  grad_clip_norm: 10.0
scheduler:
  type: cosine_decay_with_warmup
  num_warmup_steps: 200
  num_decay_steps: 8000
  peak_lr: 3.0e-4
  decay_lr: 3.0e-6
input_features: [observation.state, observation.environment_state]
weighting: awr
# Frames drawn in proportion to their weight (full batches; a no-op for bc / filtered_bc).
weighted_sampling: true
batch_size: 64
steps: 8000
save_freq: 2000
log_freq: 100
