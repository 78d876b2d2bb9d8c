# Table 3, row 5: L_res + L_pp + L_homo with M_cert; no L_consist, no M_static.
schedule:
  distill: {consist: 0.0, static_mask: false}
