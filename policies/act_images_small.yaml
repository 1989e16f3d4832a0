# ACT from both cameras (96 px sim images) plus state, sized for a single GPU or a patient CPU.
# srpo-train --config_path=policies/act_images_small.yaml --dataset.root=DIR --output_dir=OUT --seed=S
policy:
  type: act
  pretrained_backbone_weights: null  # ImageNet weights would be a download
  vision_backbone: resnet18
  chunk_size: 10
  n_action_steps: 10
  dim_model: 256
  dim_feedforward: 1024
  n_heads: 8
  n_encoder_layers: 2
  n_decoder_layers: 1
  n_vae_encoder_layers: 2
  latent_dim: 32
weighting: awr
batch_size: 16
steps: 5000
save_freq: 1000
log_freq: 100
