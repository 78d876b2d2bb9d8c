# Table 3, row 1 "MonoPP w/o theta_pp": no planar-parallax teacher and no L_homo, i.e. a plain
# Monodepth2-style model (min reprojection + auto-mask + smoothness). It has no reason to be
# metric. Use on top of a dataset config: --config configs/kitti_monopp.yaml --config this.
model:
  teacher: false
schedule:
  warmup: {homo: 0.0}          # for base configs that start L_homo in the warm-up
  homography: {homo: 0.0}
  distill: {homo: 0.0, consist: 0.0, static_mask: false}
