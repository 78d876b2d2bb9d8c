# MonoPP on one short real clip (tens of frames) on a 2-core CPU, from scratch, in minutes.
# DATA holds the frames folder(s) and camera.yaml (fx, fy, cx, cy, image_width, image_height,
# camera_height; pitch/roll optional). Write the split first (README "Real video"):
#   python -m monopp.data.folder --data-path DATA --out SPLITS/clip/train_files.txt \
#       --val-out SPLITS/clip/val_files.txt --val-fraction 0.1
#   python -m monopp.train --config configs/clip_cpu.yaml data.data_path=DATA \
#       data.splits_dir=SPLITS --run-dir RUN
# What differs from configs/kitti_monopp.yaml, and why: see README "Real video" (measured).
data:
  dataset: folder
  data_path: data/clip
  splits_dir: splits_clip
  split: clip
  height: 64                 # pixels, multiple of 32: CPU-sized
  width: 192
  num_workers: 2
  flip_prob: 0.0             # a clip that turns one way: mirroring makes its mean turn zero

model:
  mono_encoder_layers: 18
  warp_encoder_layers: 18
  pose_encoder_layers: 18
  pretrained: none           # no downloads
  num_scales: 1
  initial_depth: 10.0
  pose_translation_scale: 1.0
  pose_rotation_scale: 0.1   # radians per unit: a real turn (2.5 deg a frame) is 0.44 units
  initial_speed: 1.0         # m/frame straight ahead at the start: L_homo is flat in the
                             # length below ~half the true one, so a pose net at zero stays
  road_normal: learned       # the camera files give no pitch / roll: learn a correction
  depth_slope_floor: 1.0e-6  # the sigmoid's backward never exactly 0: with SIFT's prior two
                             # of three sequence-2 students saturated at max_depth without it

loss:
  homo_pose_grad: translation  # L_homo trains the translation; L_mono the rotation
  flat:
    prior_fallback: 0.3
  two_view:                  # the prior's per-pair estimate: SIFT, about 3x more accurate in
    detector: sift           # the direction of travel than ORB (sequence 2: 0.58 deg median);
    ratio: 0.7               # unaligned ATE 0.060 / 0.066 / 0.062 m on seeds 0 / 1 / 2
    ransac_px: 0.3           # against ORB's 0.074 / 0.050 / 0.078 (README "Real video")

optim:
  batch_size: 4
  learning_rate: 3.0e-4
  lr_milestones: [25]        # x0.1 for the distillation stage: at the full rate its rebuilt
                             # optimiser undid stage 2 on KITTI_sequence_2 (L_homo 0.04 -> 0.13)

schedule:                    # 5 / 20 / 5 epochs (24 before: the raw-40 lidar AbsRel 0.244 /
                             # 0.290 / 0.339 on seeds 0 / 1 / 2, with 30: 0.255 / 0.270 / 0.292);
                             # L_homo from the first step
  warmup:                    # prior: the pose net's rotation and direction against each
    epochs: 5                # pair's two-view estimate (SIFT + essential matrix; never the
    homo: 10.0               # length, which stays L_homo's): without it the from-scratch
    prior: 10.0              # pose net misses the turn of KITTI_sequence_2 (README "Real video")
  homography:
    epochs: 20
    homo: 10.0
    prior: 10.0
  distill:
    epochs: 5
    homo: 10.0
    prior: 10.0

train:
  run_dir: runs/clip
  log_every_steps: 5
  image_log_every_steps: 0
  checkpoint_every_steps: 0
