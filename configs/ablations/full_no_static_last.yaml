# Table 3, row 8 (dagger): "the full model but without the further masking of L_mono by
# M_static in the final 5 epochs". Every loss and mask of the full model, except that the
# distillation stage does not mask L_mono by M_static; M_static still restricts L_consist.
# The row's ticks in the paper (no L_consist, M_static on) cannot both hold: without
# L_consist and without masking L_mono, M_static acts on nothing, which is the run of
# no_consist_no_static.yaml (row 5; the paper's rows 5 and 8 differ by 0.001 AbsRel). This
# file follows the dagger's words, so that the row is a run of its own.
schedule:
  distill: {static_mask: false}
loss:
  consist_static_mask: true
