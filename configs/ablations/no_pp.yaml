# Table 3, row 7: no L_pp; everything else on.
schedule:
  warmup: {pp: 0.0}
  homography: {pp: 0.0}
