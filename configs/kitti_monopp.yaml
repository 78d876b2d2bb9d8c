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

# Departures from the paper's recipe, measured at CPU size on the synthetic world (README
# "Training", "The KITTI recipe's start"): the warm-up without L_homo left the from-scratch
# pose sideways, L_homo then shrank it under the 0.1 m teacher gate and the scale was lost
# (test ratio GT/pred 4.2 with prior_fallback 0, where M_flat stayed empty and L_homo read 0
# for three epochs; 14 with the trapezoid prior, the teacher gated off from epoch 2). With
# L_homo from the first step on the trapezoid prior and the translation in metres per unit
# (the demo) it was metric (0.97). With ImageNet weights and 80k steps the paper's start may well work; these
# settings are the ones measured to.
  pose_translation_scale: 1.0  # metres per unit (Monodepth2's 0.01 reached metres ~100x slower)

loss:
  flat:
    prior_fallback: 0.3        # the trapezoid as M_flat until the student's depth has a road

optim:
  batch_size: 12
  learning_rate: 1.0e-4      # constant Adam learning rate

schedule:                    # 25 epochs in three stages
  warmup:
    epochs: 5                # L_mono + L_res + L_pp, and L_homo from the first step (see above)
    homo: 10.0
  homography:
    epochs: 15               # L_homo: the pose becomes metric
    homo: 10.0
  distill:
    epochs: 5                # teacher frozen: + L_consist, L_mono masked by M_static
    homo: 10.0

train:
  run_dir: runs/kitti_monopp
