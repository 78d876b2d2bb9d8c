# MonoPP on Cityscapes (paper Sec. 4): preprocessed sequences, 512x192, per-city calibration.
# Run: python -m monopp.train --config configs/cityscapes_monopp.yaml
data:
  dataset: cityscapes
  data_path: data/cityscapes
  split: cityscapes_preprocessed
  height: 192                # pixels, multiple of 32
  width: 512
  source_frames: [-1, 1]
  cityscapes_camera: per_image  # height / pitch / roll from each triplet's <stem>_camera.json
  camera_height: 1.22        # metres; the Cityscapes readers use it only with
  camera_pitch_deg: 2.18     # cityscapes_camera: config (degrees, positive = looking down)
  intrinsics: calib          # K from each recording's calibration file

model:
  mono_encoder_layers: 50
  warp_encoder_layers: 50
  pose_encoder_layers: 18
  pretrained: imagenet

optim:
  batch_size: 12
  learning_rate: 1.0e-4

train:
  run_dir: runs/cityscapes_monopp
