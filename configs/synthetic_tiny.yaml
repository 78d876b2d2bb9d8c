# A baby config: tiny images of the synthetic world, one epoch per stage, small nets, no
# downloads. For smoke tests and debugging on a CPU; generates its data at first use.
# Run: python -m monopp.train --config configs/synthetic_tiny.yaml
data:
  dataset: synthetic
  data_path: data/synthetic_tiny      # written at first use (KITTI raw layout), then reused
  splits_dir: data/synthetic_tiny/splits
  split: synthetic
  height: 64                 # pixels, multiple of 32
  width: 128
  num_workers: 0             # load in the main process
  synthetic:
    sequences: 4             # 2 train, 1 val, 1 test
    frames: 6
    val_sequences: 1
    test_sequences: 1
    moving_objects: 2

model:
  mono_encoder_layers: 18
  warp_encoder_layers: 18
  pose_encoder_layers: 18
  pretrained: none           # never download weights

optim:
  batch_size: 2

schedule:                    # every stage runs, for one epoch each
  warmup:
    epochs: 1
  homography:
    epochs: 1
  distill:
    epochs: 1

train:
  run_dir: runs/synthetic_tiny
  log_every_steps: 1
