# The out-of-the-box demo: MonoPP on the synthetic world on a CPU, all three stages.
# The dataset is generated into data/synthetic at first use and reused afterwards.
# Run: python -m monopp.train --config configs/synthetic_demo.yaml
data:
  dataset: synthetic
  data_path: data/synthetic
  splits_dir: data/synthetic/splits
  split: synthetic
  height: 64                 # pixels, multiple of 32: small enough for a CPU
  width: 192
  num_workers: 2
  synthetic:
    sequences: 10            # 8 train, 1 val, 1 test
    frames: 30
    val_sequences: 1
    test_sequences: 1
    moving_objects: 2
    lead_car_fraction: 0.25
    standstill_fraction: 0.05
    creep_fraction: 0.05

model:
  mono_encoder_layers: 18    # the paper uses ResNet-50; 18 keeps the demo CPU-sized
  warp_encoder_layers: 18
  pose_encoder_layers: 18
  pretrained: none           # no downloads

optim:
  batch_size: 4
  learning_rate: 1.0e-4

schedule:                    # the paper's 5 / 15 / 5 proportions, shortened
  warmup:
    epochs: 1
  homography:
    epochs: 3
  distill:
    epochs: 1

train:
  run_dir: runs/demo
  log_every_steps: 10
  image_log_every_steps: 100
  checkpoint_every_steps: 200
