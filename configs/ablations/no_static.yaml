# Table 3, row 6 (dagger): the full losses with M_cert, but M_static neither masks L_mono in
# the last stage nor restricts L_consist.
schedule:
  distill: {static_mask: false}
loss:
  consist_static_mask: false
