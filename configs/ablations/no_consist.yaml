# Table 3, row 9 (the paper's best Abs Rel together with the full model): no L_consist.
schedule:
  distill: {consist: 0.0}
