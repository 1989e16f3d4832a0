# The srpo-demo policy (srpo_lerobot/demo.py): ACT from state only (observation.state +
# observation.environment_state), sized to train in a few minutes on 2 CPU cores.
#   srpo-train --config_path=policies/act_state_demo.yaml --dataset.root=DIR --weighting=awr --output_dir=OUT --seed=0
policy:
  type: act
  device: cpu
  chunk_size: 10
  n_action_steps: 10
  dim_model: 128
  dim_feedforward: 512
  n_heads: 4
  n_encoder_layers: 2
  n_decoder_layers: 1
  n_vae_encoder_layers: 2
  latent_dim: 16
input_features: [observation.state, observation.environment_state]
weighting: awr
batch_size: 32
steps: 3000
save_freq: 1000
log_freq: 100
