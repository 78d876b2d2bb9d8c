# The out-of-the-box demo: MonoPP on the synthetic world on a CPU, all three stages, 9-17 min of training
# on 2 cores with native bf16 (AVX512-BF16 / AMX; two hosts of one CPU model); about 3x that in float32
# on an AVX2-only CPU.
# The dataset is generated into data/synthetic at first use and reused afterwards.
# This file alone is the full model (the study's last row), what `make demo` trains.
# Run: python -m monopp.train --config configs/synthetic_demo.yaml [--config configs/ablations/no_consist.yaml]
#
# What differs from the paper's KITTI recipe, and why (measured, see README "The demo"):
# the budget is 1232 steps instead of ~80k, from scratch instead of ImageNet weights.
# - loss.flat.prior_fallback 0.1: an untrained student's depth has no road structure, so the
#   normal test finds no road pixel; the trapezoid prior stands in until it does. At 0.3 it
#   never stopped: a trained student's road covers 17-23% of the trapezoid, so L_homo read the
#   whole prior all run, parked cars included (35% of it on one training drive, where L_homo's
#   minimum then lies at 1.2-1.3x the true translation and the pose net came out 22% long).
#   At 0.1 seeds 0 / 1 / 2: test ratio 1.037 / 1.001 / 0.992 (0.961 / 0.924 / 0.906 at 0.3),
#   metric AbsRel 0.125 / 0.122 / 0.151 (0.137 / 0.143 / 0.176), median-scaled 0.127 / 0.125
#   / 0.153 (0.137 / 0.133 / 0.155), W ratio 1.004 / 1.026 / 0.956 (0.941 / 0.938 / 0.883)
#   (docs/experiments.md "Where the scale's error lies"). configs/clip_cpu.yaml keeps 0.3: on
#   the real clip 0.1 gave scale GT/pred 0.939 / 0.947 against 0.951 / 0.943 (seeds 0 / 1).
# - L_homo from the first step, weight 10: with L_mono alone the from-scratch pose net
#   learns a sideways translation in the warm-up (cosine to the true motion ~0.4 after 56
#   steps); L_homo on the road gives it the direction and the metric length within ~100.
# - pose_translation_scale 1 (metres per unit): the Monodepth2 factor 0.01 made the
#   translation ~100x slower to reach metres under Adam's bounded steps.
# - initial_depth 3 m everywhere: a wrong, arbitrary start (the scenes' median is ~5x that),
#   the same for the control run, so neither is metric by initialisation.
# - num_scales 1: halves the step time on a CPU.
# - L_consist weight 0.1 (the paper's sum reads as 1): in one distillation epoch from the same
#   end-of-stage-2 checkpoints of seeds 0, 1, 2, weight 1 moved the test ratio to 1.150, 0.548,
#   2.193; weight 0.1 to 1.024, 0.797, 1.234; none to 1.041, 0.702, 1.160
#   (scripts/distill_branch.py, README "The teacher and the distillation, measured"): by the
#   end of stage 2 the teacher's D_pp is worse than the student's depth on its own pixels
#   here, and at weight 1 its shape overrules L_mono.
# - epochs 1 / 4 / 1 and the distillation epoch at a tenth of the learning rate: with 1 / 3 / 1
#   at the full rate the one distillation epoch moved seed 2's scale from 1.28 to 1.59
#   (validation), test ratios 1.016 / 0.951 / 1.269 for seeds 0 / 1 / 2; the tenth alone gave
#   1.045 / 1.020 / 1.037 but left seed 1's structure at AbsRel 0.374; with the fourth
#   homography epoch 0.953 / 0.953 / 0.999, metric AbsRel 0.205 / 0.245 / 0.186
#   (docs/experiments.md "The demo's learning-rate schedule").
# - learning rate 4e-4 (the Monodepth2 1e-4 is for ImageNet-initialised encoders): from
#   scratch in 336 steps even a student trained on the GT depth itself reaches only median-
#   scaled AbsRel 0.185 at 1e-4 and 0.139 at 4e-4 (3 seeds); here seeds 0 / 1 / 2 at 4e-4: ratio
#   1.051 / 0.967 / 1.038, median-scaled AbsRel 0.180 / 0.179 / 0.192 (1e-4: 0.195 / 0.244
#   / 0.190); 8e-4 collapsed seed 1 to the minimum depth (docs/experiments.md "The demo's
#   learning rate, and what 336 steps allow").
# - epochs 1 / 12 / 1 (784 steps) under train.precision auto (bf16 autocast in channels-last
#   memory where the CPU has AVX512-BF16 / AMX, float32 elsewhere): at 1 / 4 / 1 (336 steps,
#   float32) seeds 0 / 1 / 2 reached median-scaled AbsRel 0.180 / 0.179 / 0.192; at 784 steps
#   in bf16 0.165 / 0.170 / 0.143, d1 0.797 / 0.813 / 0.823, ratio 1.008 / 0.998 / 0.965
#   (one thread each; docs/experiments.md "The demo at 784 steps in bfloat16"). On the
#   AVX512-BF16 EPYC a stage-2 step took 0.79 s in bf16 against 0.97 s in float32 (2 threads,
#   the same session): the margin that keeps 784 steps inside the demo's 20 minutes there.
# - optim.hold_idle_teacher: on a step whose L_res / L_pp read no pixel (no pair over
#   loss.min_translation) Adam's momentum alone ran the flow head's logits into a saturated
#   sigmoid, and the teacher died in seeds 2 and 3 (float32 and bf16). With the hold the four
#   float32 seeds 0-3 all keep a teacher (coverage 0.46-0.81 from epoch 1): ratio 0.996 /
#   1.007 / 0.937 / 0.949, median-scaled AbsRel 0.154 / 0.166 / 0.147 / 0.162 (0.157 +-
#   0.009) against 0.922 / 0.999 / 0.978 / 0.950 and 0.161 +- 0.017 without
#   (docs/experiments.md "Holding an idle teacher").
# - model.teacher_mono_grad false: the teacher reads the student's encoder features but its
#   losses (L_res, L_pp, the flow smoothness) do not train that encoder. At 192x64 and 784
#   steps the teacher's D_pp is worse than the student's depth (its flow 0.3-0.4 px off:
#   README "Where the teacher's error comes from"), and its gradient into the shared encoder
#   cost the student structure: seeds 0-3 median-scaled AbsRel 0.157 / 0.144 / 0.142 / 0.155
#   (0.150 +- 0.008) against 0.154 / 0.166 / 0.147 / 0.162 (0.157 +- 0.009), the separate
#   world 0.162 +- 0.002 against 0.171 +- 0.011, ratio 0.994 / 1.001 / 0.947 / 0.922
#   (docs/experiments.md "Where the teacher's error comes from").
# - model.initial_speed 0.1 (the pose net starts straight ahead at a tenth of the world's
#   speed: a direction, not a scale). Without it a seed whose pose net starts backwards
#   follows the short translation down to the 0.1 m minimum depth, a fixed point no loss
#   leaves: seed 3 died that way by step 40 in bf16 on the AVX512-BF16 EPYC, and with
#   train.conv_weight_grad gemm + model.depth_slope_floor on the AVX2-only EPYC; where it
#   lives, a slow start costs structure (float32, AVX512 EPYC: seeds 1 / 3 at 0.47-0.50 on
#   the validation sequence through epochs 0-3, median-scaled AbsRel 0.203 / 0.161). Over six
#   float32 seed-CPU pairs median-scaled AbsRel 0.156 +- 0.010 with it against 0.162 +-
#   0.022 without, in bf16 seeds 0-3 0.161 +- 0.007 (the test ratio 0.959-0.983, W AbsRel
#   0.169 +- 0.004) against the three live seeds' 0.159 +- 0.015 (W 0.182 +- 0.010)
#   (bf16 seeds 4 / 5: 0.170 / 0.168 against 0.154 / 0.161; docs/experiments.md "The forward
#   start on two CPUs"): the structure the same within the spread, the worst run and the
#   deaths not. The step log's speed / depth_median show a start in its
#   first 20 steps (README "Where the scale stands").
# - epochs 1 / 20 / 1 (1232 steps; 1 / 12 / 1 before): bf16 seeds 0-5 on the AVX512-BF16
#   EPYC (one thread each) median-scaled AbsRel 0.163 / 0.148 / 0.142 / 0.141 / 0.151 / 0.158
#   (0.150 +- 0.009), every d1 >= 0.799, ratio 0.939-1.020, against 0.154 / 0.160 / 0.160 /
#   0.170 / 0.170 / 0.168 (0.164 +- 0.007) at 784 steps; most of the gain on the parked cars
#   (per-class AbsRel 0.33 against 0.38), the structure the depth misses most. On the separate
#   world W the two lengths are level within the spread (0.166 +- 0.017 against 0.171 +- 0.006):
#   the gain is on the demo world's unseen drive, not yet across worlds (docs/experiments.md
#   "Longer training, four decoder scales, and where the error lies"). The 1.6x steps cost
#   ~4 min of the demo on that CPU; model.num_scales 4 instead costs 1.9x a step and gave no
#   gain (0.148 / 0.165 against 0.154 / 0.160); loss.automask false at 1232 steps is worse
#   (0.187 / 0.205 against 0.163 / 0.148, the parked cars too).
# - loss.mono_coarse [4] (L_mono once more at a quarter of the size, the depth averaged through
#   its inverse; README "A coarse L_mono"): the near parked cars' plain bodies give L_mono a
#   basin of +-30% in depth and the student sat at 1.4-2.1x their depth on its flat part (a
#   quarter of all the error). Seeds 0-3 (bf16, one thread each, AVX512-BF16 EPYC) median-
#   scaled AbsRel 0.137 / 0.133 / 0.155 / 0.139 (0.141 +- 0.010) against 0.163 / 0.148 /
#   0.142 / 0.141 (0.149 +- 0.010), on W 0.147 / 0.143 / 0.166 / 0.147 (0.151 +- 0.010)
#   against 0.170 / 0.156 / 0.173 / 0.148 (0.162 +- 0.012), the parked cars 0.282 against
#   0.332; the cost: the scale 4% longer on the mean (test ratio 0.961 / 0.924 / 0.906 /
#   0.952, W 0.941 / 0.938 / 0.883 / 0.920), the metric AbsRel level (0.149 against 0.150)
#   (docs/experiments.md "The near parked cars: a flat basin, and a coarse L_mono").
# - Measured and left off (docs/experiments.md "Why a demo seed dies in its first 20 steps"):
#   train.conv_weight_grad gemm (x0.88 a stage-2 step on the AVX2-only EPYC, the same
#   gradient up to round-off; with model.depth_slope_floor 1e-6 seeds 0-2 median-scaled
#   AbsRel 0.159 / 0.162 / 0.148, no better than without).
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
  num_scales: 1
  initial_depth: 3.0
  pose_translation_scale: 1.0
  teacher_mono_grad: false   # the teacher's losses leave the student's encoder (see the header)
  initial_speed: 0.1         # m/frame straight ahead at the start: a direction (see the header)

loss:
  mono_coarse: [4]           # L_mono once more at a quarter of the size (see the header)
  flat:
    prior_fallback: 0.1      # the trapezoid prior only while the student has no road (see the header)

optim:
  batch_size: 4
  learning_rate: 4.0e-4      # from scratch (see the header)
  lr_milestones: [21]        # x0.1 for the distillation epoch (see the header)
  hold_idle_teacher: true    # no teacher step without teacher pixels (see the header)

schedule:                    # the paper's 5 / 15 / 5, shortened (stage 2 the longest)
  warmup:
    epochs: 1
    homo: 10.0
  homography:
    epochs: 20                # 1232 steps in all (see the header)
    homo: 10.0
  distill:
    epochs: 1
    homo: 10.0
    consist: 0.1

train:
  run_dir: runs/demo
  log_every_steps: 10
  image_log_every_steps: 100
  checkpoint_every_steps: 0  # at epoch ends only: an epoch is 56 steps, each save 0.4 GB
  precision: auto            # bf16 where the CPU computes it natively (see the header)
  stop_on_collapse: true     # a dead student stops the demo in minutes, not at its end
