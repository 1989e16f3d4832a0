# Diffusion Policy from both cameras (96 px sim images, random 84 px crops) plus state.
# srpo-train --config_path=policies/diffusion_images_small.yaml --dataset.root=DIR --output_dir=OUT --seed=S
policy:
  type: diffusion
  pretrained_backbone_weights: null  # ImageNet weights would be a download
  use_group_norm: true  # batch norm is meant for pretrained statistics
  vision_backbone: resnet18
  crop_shape: [84, 84]
  n_obs_steps: 2
  horizon: 16
  n_action_steps: 8
  down_dims: [64, 128, 256]
  diffusion_step_embed_dim: 64
  spatial_softmax_num_keypoints: 32
  num_train_timesteps: 100
weighting: awr
batch_size: 16
steps: 5000
save_freq: 1000
log_freq: 100
