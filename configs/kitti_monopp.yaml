# MonoPP on KITTI (paper Sec. 4): Eigen-Zhou split, 640x192, metric scale from the camera height.
# Run: python -m monopp.train --config configs/kitti_monopp.yaml
data:
  dataset: kitti
  data_path: data/kitti
  split: eigen_zhou          # Zhou et al.'s subset of the Eigen training split
  height: 192                # pixels, multiple of 32
  width: 640
  source_frames: [-1, 1]     # previous and next frame
  camera_height: 1.65        # metres, KITTI camera above the road
  camera_pitch_deg: 0.0      # degrees, positive = looking down
  intrinsics: fixed          # the KITTI normalised K for every image

model:
  mono_encoder_layers: 50    # student (ResNet-50), the only net used at test time
  warp_encoder_layers: 50    # teacher's warping encoder (ResNet-50)
  pose_encoder_layers: 18    # pose net (ResNet-18)
  pretrained: imagenet       # ImageNet-initialised encoders

optim:
  batch_size: 12
  learning_rate: 1.0e-4      # constant Adam learning rate

schedule:                    # 25 epochs in three stages
  warmup:
    epochs: 5                # L_mono + L_res + L_pp
  homography:
    epochs: 15               # + L_homo: the pose becomes metric
  distill:
    epochs: 5                # teacher frozen: + L_consist, L_mono masked by M_static

train:
  run_dir: runs/kitti_monopp
