# Table 3, row 3: L_consist + L_homo, without L_res, L_pp, M_static and M_cert (the teacher
# is never trained by its own losses; L_consist on every pixel with a teacher depth).
schedule:
  warmup: {res: 0.0, pp: 0.0}
  homography: {res: 0.0, pp: 0.0}
  distill: {static_mask: false}
loss:
  certainty_mask: false
  consist_static_mask: false
