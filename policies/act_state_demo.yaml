# srpo-demo's ACT: the policy benchmark's recipe (act_state_bench.yaml: state only, 10-step chunks,
# cosine learning rate) shortened to 3,500 steps so that the demo's three trainings, run side by
# side with one torch thread each, fit its 20-minute budget on 2 cores (filtered BC on put_apple:
# 17/30 validation episodes at 2,500 steps, 28/30 at 5,000, 30/30 at 7,500: compare methods by
# the benchmark's 8,000-step figures, not by the demo's).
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
  num_decay_steps: 3500
  peak_lr: 3.0e-4
  decay_lr: 3.0e-6
input_features: [observation.state, observation.environment_state]
weighting: awr
# Frames drawn in proportion to their weight (full batches; a no-op for bc / filtered_bc).
weighted_sampling: true
batch_size: 64
steps: 3500
save_freq: 3500
log_freq: 100
