"""The deployed student and the machinery behind ``python -m monopp.infer``.

Modules:

- :mod:`monopp.deploy.model`: :class:`DepthModel` (RGB in [0, 1] to depth in metres) and
  :func:`load_depth_model` (the student, config and camera of a checkpoint); evaluation,
  inference and ONNX export all load the student this way.
- :mod:`monopp.deploy.paths`: the inference paths (fp32, channels-last with folded BatchNorm,
  bf16 / fp16 autocast), :func:`select_path` (the fastest within 1 % of float32) and the probe.
- :mod:`monopp.deploy.camera`: the intrinsics and camera pose of the input frames (flags, a
  camera file, the checkpoint's own camera, or KITTI's normalised K).
- :mod:`monopp.deploy.frames`: the input frames (an image, a folder of images or a video).
- :mod:`monopp.deploy.outputs`: the files written per frame (depth .npy / mm .png, disparity
  .png, .ply) and the all-or-nothing staging folder.
- :mod:`monopp.deploy.run`: :func:`run_inference` (predict and write every frame, then
  ``summary.json``) and :func:`format_summary` (the console summary).

The command line is :mod:`monopp.infer`. This package imports nothing itself: import the
module you need.
"""
