# Table 3, row 4: all four losses, but neither M_static nor M_cert.
schedule:
  distill: {static_mask: false}
loss:
  certainty_mask: false
  consist_static_mask: false
