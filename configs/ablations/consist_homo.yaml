# Table 3, row 3: L_consist + L_homo, without L_res, L_pp, M_static and M_cert; L_consist on
# every pixel with a teacher depth.
# What it can and cannot reproduce: with res = pp = 0 in every stage the teacher is never
# trained. Its flow heads start at zero (m = 0, the road plane), the only term that reaches
# it is the flow smoothness, whose gradient on a constant flow is exactly 0, and L_consist's
# D_pp is detached; so D_pp stays the road plane's depth on every pixel below the horizon.
# The row shows what L_consist does with that "teacher" (it pulls the student's normalised
# depth towards a flat road); it cannot reproduce the paper's row 3, where L_consist improves
# on L_homo alone (0.124 -> 0.115 AbsRel), so the paper's teacher must have learnt there.
schedule:
  warmup: {res: 0.0, pp: 0.0}
  homography: {res: 0.0, pp: 0.0}
  distill: {static_mask: false}
loss:
  certainty_mask: false
  consist_static_mask: false
